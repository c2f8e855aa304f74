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

from gppo.algorithms import Progress, train
from gppo.checkpoint import save_checkpoint
from gppo.evaluation import EvalResult, evaluate
from gppo.study.plan import RunSpec
from gppo.study.provenance import package_versions
from gppo.study.tracking import (
    TAG_PREFIX,
    MetricBuffer,
    RunTracker,
    Store,
    metric_key,
    shared_store,
)

log = logging.getLogger(__name__)

#: Offset between a run's training seed and its evaluation seeds: evaluation episodes never
#: reuse the training env's reset seeds.
EVAL_SEED_OFFSET = 10_000


@dataclass(frozen=True)
class TrackingContext:
    """Where a worker records its run: the store, the experiment and the study's parent run."""

    uri: str
    experiment_id: str
    parent_run_id: str
    provenance: Mapping[str, str]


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


def execute_run(
    run: RunSpec,
    context: TrackingContext,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> RunOutcome:
    """Train and evaluate one grid cell, recording it as a child run; see the module docstring.

    ``on_progress(name, done, total)`` (optional) hears of training progress in the budget's
    unit, for the runner's live display.
    """
    started = time.perf_counter()
    store = shared_store(context.uri)
    mlflow_run = store.call(
        store.client.create_run,
        context.experiment_id,
        tags=run_tags(run, context),
        run_name=run.name,
    )
    run_id = mlflow_run.info.run_id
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
        buffer = MetricBuffer(store, run_id)
        env, budget = run.env_spec(), run.budget

        def report(progress: Progress, /) -> None:
            if on_progress is not None:
                done = progress.env_steps if budget.unit == "steps" else progress.episodes
                on_progress(run.name, done, budget.amount)

        callback = _callbacks(RunTracker(buffer), PeriodicEvaluator(run, buffer), report)
        config, result = train(run.algorithm, env, run.seed, budget, run.config, callback)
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
    logging.getLogger("gppo").removeHandler(handler)
    try:
        store.call(store.client.log_text, run_id, log_buffer.getvalue(), "run.log")
        if tb is not None:
            store.call(store.client.log_text, run_id, tb, "traceback.txt")
    finally:
        store.call(store.client.set_terminated, run_id, status)
