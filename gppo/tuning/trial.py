"""One trial: a run on each of its seeds (the run core) with a pruning reporter, scored, and
recorded in its nested MLflow run.

Trials do not save resumable training states: a trial cut off by a dead process is failed by
its stopped heartbeat and the search runs a new trial in its place (with the sampler's next
suggestion, not the same parameters), so there is no run to continue.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import optuna
from optuna.trial import Trial

from gppo.algorithms import Progress, get_algorithm
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.evaluation import EvalResult
from gppo.run_core import EvaluationPlan, RunHooks, RunPlan, execute
from gppo.study.session import TrackingContext
from gppo.tracking.metric_buffer import MetricBuffer
from gppo.tracking.store import shared_store
from gppo.tracking.tags import TRIAL_STATE, trial_tags
from gppo.tuning.job import TuningJob
from gppo.tuning.search import score, suggest

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrialEvent:
    """For progress: a trial started (``state`` None), reported a periodic evaluation
    (``EVALUATED``, its ``value``; ``note`` says which) or ended (COMPLETE, PRUNED, FAIL)."""

    number: int
    params: Mapping[str, Any]
    state: str | None = None
    value: float | None = None
    seconds: float = 0.0
    note: str = ""


EventSink = Callable[[TrialEvent], None]


def _objective_value(results: Sequence[EvalResult]) -> float:
    """A trial's value on one evaluation: the mean return over the objective's dynamics."""
    return float(np.mean([res.mean for res in results]))


class _PruningReporter:
    """Periodic evaluations of a trial's runs: each is reported to Optuna as the trial's next
    pruning step (counted across its seeds), and training stops if the pruner says so."""

    def __init__(
        self, trial: Trial, buffer: MetricBuffer, events: EventSink, seed: int = 0
    ) -> None:
        self.trial, self.buffer, self.events, self.seed = trial, buffer, events, seed
        self.step = 0

    def __call__(self, progress: Progress, results: Sequence[EvalResult]) -> None:
        value = _objective_value(results)
        self.trial.report(value, self.step)
        self.buffer.add("trial/intermediate", value, self.step)
        self.buffer.add(f"seed:{self.seed}/eval_return", value, progress.env_steps)
        self.step += 1
        where = f"evaluation {self.step} (seed {self.seed}, {progress.env_steps} steps)"
        self.events(TrialEvent(self.trial.number, {}, "EVALUATED", value, note=where))
        if self.trial.should_prune():
            raise optuna.TrialPruned(f"{where}: {value:.4g}")


def trial_plan(job: TuningJob, params: Mapping[str, Any], seed: int) -> RunPlan:
    """One seed of a trial as the run core takes it: the job's algorithm, env and budget, the
    study's overrides with the trial's parameters on top, evaluated on the objective's
    dynamics."""
    t = job.tuning
    return RunPlan(
        t.algorithm,
        EnvSpec(t.env, parse_perturbation(t.perturbation), job.num_envs),
        seed,
        t.budget,
        EvaluationPlan(
            tuple(parse_perturbation(text) for text in t.evaluate),
            job.evaluation.episodes,
            job.evaluation.action_modes[:1],  # a trial's objective: the headline mode
            job.evaluation.every,
            job.evaluation.periodic_episodes,
        ),
        get_algorithm(t.algorithm).make_config({**job.base, **params}),
        arithmetic=job.arithmetic,
    )


def run_trial(job: TuningJob, context: TrackingContext, trial: Trial, events: EventSink) -> float:
    """Train and score one trial, one run (:func:`gppo.run_core.execute`) per seed, recording
    it in its MLflow run."""
    started = time.perf_counter()
    params = {name: suggest(trial, name, p) for name, p in job.tuning.space.items()}
    store = shared_store(context.uri)
    tags = trial_tags(
        trial.number,
        job.optuna_name,
        job.tuning.algorithm,
        job.tuning.env,
        context.parent_run_id,
        context.provenance,
    )
    run_id = store.create_run(context.experiment_id, tags, f"trial-{trial.number:03d}")
    buffer: MetricBuffer | None = None
    state, status, note, value = "FAIL", "FAILED", "", None
    # Everything after the run exists is inside the try: an interrupt at any point still
    # leaves the run terminated with the trial's state.
    try:
        trial.set_user_attr("mlflow_run_id", run_id)
        store.log_batch(run_id, params=params)
        buffer = MetricBuffer(store, run_id)
        reporter = _PruningReporter(trial, buffer, events)
        events(TrialEvent(trial.number, params))
        finals = []
        for seed in job.tuning.seeds:
            reporter.seed = seed
            output = execute(trial_plan(job, params, seed), RunHooks(periodic=reporter))
            final = _objective_value(output.evaluations)
            finals.append(final)
            buffer.add(f"seed:{seed}/final_return", final, len(finals))
        value = score(finals, job.tuning.objective)
        buffer.add("objective", value, 0)
        state, status = "COMPLETE", "FINISHED"
        return value
    except optuna.TrialPruned as pruned:
        state, status, note = "PRUNED", "KILLED", f"pruned at {pruned}"
        raise
    except KeyboardInterrupt:
        state, status, note = "FAIL", "KILLED", "interrupted"
        raise
    except Exception as err:  # recorded, then Optuna marks the trial FAIL
        note = f"{type(err).__name__}: {err}"
        trial.set_user_attr("error", note)
        store.log_text(run_id, traceback.format_exc(), "traceback.txt")
        raise
    finally:
        try:
            if buffer is not None:
                buffer.close()
        finally:
            store.set_tags(run_id, {TRIAL_STATE: state})
            store.terminate(run_id, status)
            seconds = time.perf_counter() - started
            events(TrialEvent(trial.number, params, state, value, seconds, note))
