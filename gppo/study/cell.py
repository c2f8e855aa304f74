"""One grid cell: train, evaluate, and record everything in its MLflow child run.

:func:`execute_run` is what an executor calls in a worker process (or a Ray task). It never
raises for a failing run: an exception, a NaN or an env error marks the run FAILED, with the
traceback as an artifact, and comes back as a :class:`RunOutcome`; only Ctrl-C propagates, after
marking the run KILLED.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import platform
import tempfile
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mlflow.exceptions import MlflowException

from gppo.algorithms import Checkpointing, Progress, train
from gppo.checkpoint import save_checkpoint
from gppo.evaluation import EvalResult, evaluate
from gppo.study import system_metrics
from gppo.study.plan import RunSpec
from gppo.study.provenance import package_versions
from gppo.study.states import StateMarker, StatePolicy, read_marker
from gppo.study.states import load as load_state
from gppo.study.states import remove as remove_state
from gppo.study.states import save as save_state
from gppo.study.tracking import (
    HASH,
    TAG_PREFIX,
    MetricBuffer,
    RunTracker,
    Store,
    logged_points,
    metric_key,
    shared_store,
)

log = logging.getLogger(__name__)

#: Offset between a run's training seed and its evaluation seeds: evaluation episodes never
#: reuse the training env's reset seeds.
EVAL_SEED_OFFSET = 10_000


@dataclass(frozen=True)
class TrackingContext:
    """Where a worker records its run: the store, the experiment, the study's parent run, and
    where (and how often) runs save their resumable training state (``None``: they do not),
    and whether runs record their system metrics (:mod:`gppo.study.system_metrics`)."""

    uri: str
    experiment_id: str
    parent_run_id: str
    provenance: Mapping[str, str]
    states: StatePolicy | None = None
    system_metrics: bool = False


@dataclass(frozen=True)
class RunOutcome:
    """How one grid cell ended: ``FINISHED``, ``FAILED`` or ``KILLED``.

    ``final_returns`` holds a FINISHED run's final evaluation mean return on each evaluation
    perturbation, in the study's order (empty for a run that did not finish).
    """

    name: str
    config_hash: str
    status: str
    run_id: str
    seconds: float
    error: str | None = None
    final_returns: Mapping[str, float] = field(default_factory=dict)


def flatten(prefix: str, value: Any) -> dict[str, Any]:
    """Nested dicts as dotted keys: ``{"a": {"b": 1}} -> {"a.b": 1}`` (MLflow params)."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out |= flatten(f"{prefix}.{k}" if prefix else str(k), v)
        return out
    return {prefix: value}


class EvaluationSchedule:
    """When a periodic evaluation is due: ``every`` env steps (never when ``None``), counted
    from the last one, and only on a report that carries an agent to evaluate."""

    def __init__(self, every: int | None) -> None:
        self.every = every
        self.next_at = every or 0

    def restart(self) -> None:
        """Start counting again from step 0 (the next training run)."""
        self.next_at = self.every or 0

    def due(self, progress: Progress) -> bool:
        """Whether to evaluate on ``progress``; if so, the next evaluation is scheduled."""
        if not self.every or progress.agent is None or progress.env_steps < self.next_at:
            return False
        self.next_at = progress.env_steps + self.every
        return True


class PeriodicEvaluator:
    """Evaluates the live agent every ``every`` env steps on each evaluation variant."""

    def __init__(self, run: RunSpec, buffer: MetricBuffer) -> None:
        self.run, self.buffer = run, buffer
        self.schedule = EvaluationSchedule(run.evaluation.every)

    def __call__(self, progress: Progress, /) -> None:
        if not self.schedule.due(progress):
            return
        assert progress.agent is not None  # due() only on reports that carry one
        for text in self.run.eval_perturbations:
            result = evaluate(
                progress.agent,
                self.run.env_spec(text),
                self.run.evaluation.periodic_episodes,
                self.run.evaluation.deterministic,
                seed=self.run.seed + EVAL_SEED_OFFSET,
            )
            self.buffer.add(
                metric_key("eval", text, "return_mean"), result.mean, progress.env_steps
            )


def _callbacks(*fns: Callable[[Progress], None]) -> Callable[[Progress], None]:
    def call(progress: Progress, /) -> None:
        for fn in fns:
            fn(progress)

    return call


def _evaluation_csv(results: list[EvalResult]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["perturbation", "episode", "return", "length"])
    for res in results:
        for i, (r, n) in enumerate(zip(res.returns, res.lengths, strict=True)):
            writer.writerow([str(res.env.perturbation), i, repr(float(r)), int(n)])
    return out.getvalue()


def run_tags(run: RunSpec, context: TrackingContext) -> dict[str, str]:
    """The tags that identify a child run and say what produced it."""
    return {
        "mlflow.parentRunId": context.parent_run_id,
        f"{TAG_PREFIX}role": "cell",
        f"{TAG_PREFIX}algorithm": run.algorithm,
        f"{TAG_PREFIX}env": run.env_id,
        f"{TAG_PREFIX}perturbation": run.perturbation,
        f"{TAG_PREFIX}seed": str(run.seed),
        f"{TAG_PREFIX}config_hash": run.config_hash,
        **{f"{TAG_PREFIX}{k}": v for k, v in context.provenance.items()},
        **{f"{TAG_PREFIX}version.{k}": v for k, v in package_versions().items()},
        f"{TAG_PREFIX}python": platform.python_version(),
    }


def _resumable_run(store: Store, run: RunSpec, states: StatePolicy | None) -> str | None:
    """The MLflow run to continue for ``run``: the one its saved state belongs to, if that run
    is still this cell's and unfinished. A state of a deleted or finished run is dropped."""
    if states is None or (marker := read_marker(states.folder, run.config_hash)) is None:
        return None
    try:
        previous = store.call(store.client.get_run, marker.run_id)
    except MlflowException:
        previous = None
    if (
        previous is None
        or previous.info.lifecycle_stage != "active"
        or previous.info.status == "FINISHED"
        or previous.data.tags.get(HASH) != run.config_hash
    ):
        remove_state(states.folder, run.config_hash)
        return None
    return marker.run_id


def execute_run(
    run: RunSpec,
    context: TrackingContext,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> RunOutcome:
    """Train and evaluate one grid cell, recording it as a child run; see the module docstring.

    If the cell has a saved training state (``context.states``) whose run was killed, that run
    is reopened and training continues from the state, exactly as it would have gone on; points
    it had already logged are not logged again. ``on_progress(name, done, total)`` (optional)
    hears of training progress in the budget's unit, for the runner's live display.
    """
    started = time.perf_counter()
    store = shared_store(context.uri)
    resumed_id = _resumable_run(store, run, context.states)
    if resumed_id is not None:
        store.call(store.client.update_run, resumed_id, status="RUNNING")
        run_id = resumed_id
    else:
        mlflow_run = store.call(
            store.client.create_run,
            context.experiment_id,
            tags=run_tags(run, context),
            run_name=run.name,
        )
        run_id = mlflow_run.info.run_id
    system_metrics.start(run_id, context.uri, context.system_metrics, resumed_id is not None)
    handler, log_buffer = _capture_logs()
    buffer: MetricBuffer | None = None
    try:
        spec = run.to_dict()
        store.log_batch(
            run_id,
            params=flatten(
                "",
                {
                    "config": run.config,
                    "budget": spec["budget"],
                    "env": spec["env"],
                    "seed": run.seed,
                    "evaluation": spec["evaluation"],
                },
            ),
        )
        store.call(store.client.log_text, run_id, json.dumps(spec, indent=2), "config.json")
        state = None
        if resumed_id is not None:
            assert context.states is not None
            state = load_state(context.states.folder, run.config_hash)
            log.info("run %s resumes at env step %d", run.name, state["env_steps"])
        already = logged_points(store, run_id) if resumed_id is not None else None
        buffer = MetricBuffer(store, run_id, already_logged=already)
        env, budget = run.env_spec(), run.budget

        def report(progress: Progress, /) -> None:
            if on_progress is not None:
                done = progress.env_steps if budget.unit == "steps" else progress.episodes
                on_progress(run.name, done, budget.amount)

        evaluator = PeriodicEvaluator(run, buffer)
        if state is not None:  # the schedule as it stood when the state was saved
            evaluator.schedule.next_at = int(state["cell"]["eval_next_at"])
        callback = _callbacks(RunTracker(buffer), evaluator, report)
        checkpointing = _checkpointing(run, run_id, context.states, evaluator, state)
        config, result = train(
            run.algorithm, env, run.seed, budget, run.config, callback,
            checkpointing=checkpointing,
        )  # fmt: skip
        results = []
        for text in run.eval_perturbations:
            res = evaluate(
                result.agent,
                run.env_spec(text),
                run.evaluation.episodes,
                run.evaluation.deterministic,
                seed=run.seed + EVAL_SEED_OFFSET,
            )
            results.append(res)
            for stat, value in (
                ("return_mean", res.mean),
                ("return_std", res.std),
                ("length_mean", float(res.lengths.mean())),
            ):
                buffer.add(metric_key("final", text, stat), value, result.env_steps)
        buffer.add("train/env_steps", result.env_steps, result.env_steps)
        buffer.add("train/total_episodes", result.episodes, result.env_steps)
        buffer.close()
        store.call(store.client.log_text, run_id, _evaluation_csv(results), "evaluation.csv")
        with tempfile.TemporaryDirectory() as tmp:
            path = save_checkpoint(
                Path(tmp) / "checkpoint.pt", run.algorithm, config, env, run.seed, result
            )
            store.call(store.client.log_artifact, run_id, str(path))
        if context.states is not None:
            remove_state(context.states.folder, run.config_hash)
        status, error = "FINISHED", None
    except KeyboardInterrupt:
        _close_quietly(buffer)
        _finish(store, run_id, "KILLED", handler, log_buffer, None)
        raise
    except Exception as err:  # any failure of this one run: record it, let the others go on
        error = f"{type(err).__name__}: {err}"
        log.error("run %s failed: %s", run.name, error)
        status = "FAILED"
        tb = traceback.format_exc()
        _close_quietly(buffer)
        if context.states is not None:  # a failure would recur: the next attempt starts afresh
            remove_state(context.states.folder, run.config_hash)
        _finish(store, run_id, status, handler, log_buffer, tb)
        return RunOutcome(
            run.name, run.config_hash, status, run_id, time.perf_counter() - started, error
        )
    _finish(store, run_id, status, handler, log_buffer, None)
    return RunOutcome(
        run.name,
        run.config_hash,
        status,
        run_id,
        time.perf_counter() - started,
        error,
        {text: float(res.mean) for text, res in zip(run.eval_perturbations, results, strict=True)},
    )


def _checkpointing(
    run: RunSpec,
    run_id: str,
    states: StatePolicy | None,
    evaluator: PeriodicEvaluator,
    state: dict[str, Any] | None,
) -> Checkpointing | None:
    """Save the cell's training state on the study's schedule (with what the cell itself must
    carry over: its evaluation schedule), and resume from ``state`` if given. Every metric point
    logged so far is written to the store first: a resumed run recomputes only what comes after
    its state."""
    if states is None:
        return None
    Path(states.folder).mkdir(parents=True, exist_ok=True)

    def save(engine_state: dict[str, Any]) -> None:
        evaluator.buffer.sync()
        engine_state["cell"] = {"eval_next_at": evaluator.schedule.next_at}
        marker = StateMarker(run_id, run.name, int(engine_state["env_steps"]))
        save_state(states.folder, run.config_hash, marker, engine_state)

    return Checkpointing(save, states.every_steps, states.every_seconds, resume_from=state)


def _close_quietly(buffer: MetricBuffer | None) -> None:
    """Write what a failed or killed run had logged so far; the run's failure is what counts."""
    if buffer is None:
        return
    try:
        buffer.close()
    except Exception:
        log.exception("could not write the last metrics of a failed run")


def _capture_logs() -> tuple[logging.Handler, io.StringIO]:
    """Send this process's ``gppo`` log records into a buffer that becomes the run's log."""
    buffer = io.StringIO()
    handler = logging.StreamHandler(buffer)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger = logging.getLogger("gppo")
    logger.addHandler(handler)
    if logger.level == logging.NOTSET or logger.level > logging.INFO:
        logger.setLevel(logging.INFO)
    return handler, buffer


def _finish(
    store: Store,
    run_id: str,
    status: str,
    handler: logging.Handler,
    log_buffer: io.StringIO,
    tb: str | None,
) -> None:
    """Upload the log (and traceback), then mark the run terminated with ``status``."""
    system_metrics.stop(run_id)
    logging.getLogger("gppo").removeHandler(handler)
    try:
        store.call(store.client.log_text, run_id, log_buffer.getvalue(), "run.log")
        if tb is not None:
            store.call(store.client.log_text, run_id, tb, "traceback.txt")
    finally:
        store.call(store.client.set_terminated, run_id, status)
