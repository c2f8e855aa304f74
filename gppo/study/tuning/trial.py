"""One trial: train on each of its seeds with a pruning reporter, score, and record it in its
nested MLflow run."""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import optuna
from optuna.trial import Trial

from gppo.algorithms import Progress, train
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.evaluation import evaluate
from gppo.study.cell import EVAL_SEED_OFFSET, EvaluationSchedule, TrackingContext
from gppo.study.tracking import ROLE, TAG_PREFIX, MetricBuffer, shared_store
from gppo.study.tuning.job import TuningJob
from gppo.study.tuning.search import (
    score,
    suggest,
)

log = logging.getLogger(__name__)

TRIAL_STATE = f"{TAG_PREFIX}trial_state"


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


class _PruningReporter:
    """Training callback: every ``evaluation.every`` env steps, evaluate on the objective's
    dynamics, report the value to Optuna as the trial's next pruning step (counted across its
    seeds), and stop training if the pruner says so."""

    def __init__(
        self, job: TuningJob, trial: Trial, buffer: MetricBuffer, events: EventSink
    ) -> None:
        self.job, self.trial, self.buffer, self.events = job, trial, buffer, events
        self.schedule = EvaluationSchedule(job.evaluation.every)
        self.step, self.seed = 0, 0

    def start_seed(self, seed: int) -> _PruningReporter:
        """Reset the schedule for the next seed's training; the steps go on counting."""
        self.seed = seed
        self.schedule.restart()
        return self

    def __call__(self, progress: Progress, /) -> None:
        if not self.schedule.due(progress):
            return
        value = _evaluate(
            self.job, progress.agent, self.seed, self.job.evaluation.periodic_episodes
        )
        self.trial.report(value, self.step)
        self.buffer.add("trial/intermediate", value, self.step)
        self.buffer.add(f"seed:{self.seed}/eval_return", value, progress.env_steps)
        self.step += 1
        where = f"evaluation {self.step} (seed {self.seed}, {progress.env_steps} steps)"
        self.events(TrialEvent(self.trial.number, {}, "EVALUATED", value, note=where))
        if self.trial.should_prune():
            raise optuna.TrialPruned(f"{where}: {value:.4g}")


def _evaluate(job: TuningJob, agent: Any, seed: int, episodes: int) -> float:
    """Mean evaluation return over the objective's dynamics."""
    returns = [
        evaluate(
            agent,
            EnvSpec(job.tuning.env, parse_perturbation(text), job.num_envs),
            episodes,
            job.evaluation.deterministic,
            seed=seed + EVAL_SEED_OFFSET,
        ).mean
        for text in job.tuning.evaluate
    ]
    return float(np.mean(returns))


def run_trial(job: TuningJob, context: TrackingContext, trial: Trial, events: EventSink) -> float:
    """Train and score one trial on each of its seeds, recording it in its MLflow run."""
    started = time.perf_counter()
    params = {name: suggest(trial, name, p) for name, p in job.tuning.space.items()}
    store = shared_store(context.uri)
    tags = {
        "mlflow.parentRunId": context.parent_run_id,
        ROLE: "trial",
        f"{TAG_PREFIX}trial": str(trial.number),
        f"{TAG_PREFIX}optuna_study": job.optuna_name,
        f"{TAG_PREFIX}algorithm": job.tuning.algorithm,
        f"{TAG_PREFIX}env": job.tuning.env,
        **{f"{TAG_PREFIX}{k}": v for k, v in context.provenance.items()},
    }
    run = store.call(
        store.client.create_run,
        context.experiment_id,
        tags=tags,
        run_name=f"trial-{trial.number:03d}",
    )
    run_id = run.info.run_id
    buffer: MetricBuffer | None = None
    state, status, note, value = "FAIL", "FAILED", "", None
    # Everything after the run exists is inside the try: an interrupt at any point still
    # leaves the run terminated with the trial's state.
    try:
        trial.set_user_attr("mlflow_run_id", run_id)
        store.log_batch(run_id, params=params)
        buffer = MetricBuffer(store, run_id)
        reporter = _PruningReporter(job, trial, buffer, events)
        env = EnvSpec(job.tuning.env, parse_perturbation(job.tuning.perturbation), job.num_envs)
        events(TrialEvent(trial.number, params))
        finals = []
        for seed in job.tuning.seeds:
            overrides = {**job.base, **params}
            _, result = train(
                job.tuning.algorithm,
                env,
                seed,
                job.tuning.budget,
                overrides,
                reporter.start_seed(seed),
            )
            final = _evaluate(job, result.agent, seed, job.evaluation.episodes)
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
        store.call(store.client.log_text, run_id, traceback.format_exc(), "traceback.txt")
        raise
    finally:
        try:
            if buffer is not None:
                buffer.close()
        finally:
            store.call(store.client.set_tag, run_id, TRIAL_STATE, state)
            store.call(store.client.set_terminated, run_id, status)
            seconds = time.perf_counter() - started
            events(TrialEvent(trial.number, params, state, value, seconds, note))
