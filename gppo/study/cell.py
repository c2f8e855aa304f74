"""One grid cell: its run (:mod:`gppo.run_core`), recorded in its MLflow child run.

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
import math
import tempfile
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gppo import arithmetic
from gppo.algorithms import Checkpointing, Progress
from gppo.evaluation import EPISODE_TABLE_COLUMNS, EvalResult, episode_table
from gppo.run_core import RunHooks, execute
from gppo.spec.plan import RunSpec
from gppo.study.session import TrackingContext
from gppo.study.states import StateMarker, StatePolicy, read_marker
from gppo.study.states import load as load_state
from gppo.study.states import remove as remove_state
from gppo.study.states import save as save_state
from gppo.tracking import system_metrics
from gppo.tracking.metric_buffer import MetricBuffer, RunTracker, logged_points
from gppo.tracking.records import newest
from gppo.tracking.store import Store, shared_store
from gppo.tracking.tags import (
    arithmetic_tags,
    cell_tags,
    flatten,
    metric_key,
    numerics_tags,
    role_filter,
)

log = logging.getLogger(__name__)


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


def _evaluation_csv(results: Sequence[EvalResult]) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(EPISODE_TABLE_COLUMNS)
    for perturbation, i, r, n, x in episode_table(results):
        writer.writerow([perturbation, i, repr(r), n, repr(x)])
    return out.getvalue()


def _log_summaries(
    buffer: MetricBuffer,
    prefix: str,
    names: Sequence[str],
    results: Sequence[EvalResult],
    steps: int,
) -> None:
    """``<prefix>/<variant>/<stat>`` for each evaluation variant: the mean and std of its
    returns, its mean episode length and (tasks with an ``x_position``) forward distance."""
    for text, res in zip(names, results, strict=True):
        for stat, value in (
            ("return_mean", res.mean),
            ("return_std", res.std),
            ("length_mean", float(res.lengths.mean())),
        ):
            buffer.add(metric_key(prefix, text, stat), value, steps)
        if math.isfinite(res.distance_mean):  # tasks without x_position have none
            buffer.add(metric_key(prefix, text, "distance_mean"), res.distance_mean, steps)


def _resumable_run(store: Store, run: RunSpec, states: StatePolicy | None) -> str | None:
    """The MLflow run to continue for ``run``: the one its saved state belongs to, if that run
    is still this cell's and unfinished. A state of a deleted or finished run is dropped."""
    if states is None or (marker := read_marker(states.folder, run.config_hash)) is None:
        return None
    previous = store.get_run(marker.run_id)
    if (
        previous is None
        or not previous.active
        or previous.finished
        or previous.config_hash != run.config_hash
    ):
        remove_state(states.folder, run.config_hash)
        return None
    return marker.run_id


def _earlier_attempt(store: Store, run: RunSpec, context: TrackingContext) -> str | None:
    """A run of this cell that an earlier attempt in this session left RUNNING before it saved
    a state (a Ray task retried after its node died): it is continued from step 0, not
    duplicated. The session deleted every unfinished run of the cell before it started the
    cell (bar the one its state belongs to), so a RUNNING run of the cell under the session's
    parent run can only be such an attempt."""
    found = store.runs(
        context.experiment_id, role_filter("cell", running=True, config_hash=run.config_hash)
    )
    mine = [r for r in found if r.parent_run_id == context.parent_run_id]
    return newest(mine).run_id if mine else None


def execute_run(
    run: RunSpec,
    context: TrackingContext,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> RunOutcome:
    """Train and evaluate one grid cell, recording it as a child run; see the module docstring.

    The run itself is :func:`gppo.run_core.execute`; this records what it reports. If the cell
    has a saved training state (``context.states``) whose run was killed, that run is reopened
    and training continues from the state, exactly as it would have gone on; points it had
    already logged are not logged again. An attempt that died before its first state (a
    retried Ray task) leaves a RUNNING run that the next attempt reopens and trains again
    from step 0, again without logging a point twice: one MLflow run per cell.
    ``on_progress(name, done, total)`` (optional) hears of training progress in the budget's
    unit, for the runner's live display.
    """
    started = time.perf_counter()
    store = shared_store(context.uri)
    resumed_id = _resumable_run(store, run, context.states)
    reopened_id = resumed_id or _earlier_attempt(store, run, context)
    if reopened_id is not None:
        store.reopen(reopened_id)
        run_id = reopened_id
    else:
        tags = cell_tags(run, context.parent_run_id, context.provenance)
        run_id = store.create_run(context.experiment_id, tags, run.name)
    system_metrics.start(run_id, context.uri, context.system_metrics, resumed_id is not None)
    handler, log_buffer = _capture_logs()
    buffer: MetricBuffer | None = None
    try:
        store.set_tags(run_id, arithmetic_tags(arithmetic.describe()))
        spec = run.to_dict()
        store.log_batch(
            run_id,
            params=flatten(
                "",
                {
                    "config": run.config_fields(),
                    "budget": spec["budget"],
                    "env": spec["env"],
                    "seed": run.seed,
                    "evaluation": spec["evaluation"],
                },
            ),
        )
        store.log_text(run_id, json.dumps(spec, indent=2), "config.json")
        state = None
        if resumed_id is not None:
            assert context.states is not None
            state = load_state(context.states.folder, run.config_hash)
            log.info("run %s resumes at env step %d", run.name, state["env_steps"])
        # What the reopened run logged before is recomputed exactly: not logged twice.
        already = logged_points(store, run_id) if reopened_id is not None else None
        buffer = MetricBuffer(store, run_id, already_logged=already)
        budget, tracker, metrics = run.budget, RunTracker(buffer), buffer

        def progress(report: Progress, /) -> None:
            tracker(report)
            if on_progress is not None:
                done = report.env_steps if budget.unit == "steps" else report.episodes
                on_progress(run.name, done, budget.amount)

        def periodic(report: Progress, results: Sequence[EvalResult]) -> None:
            for text, res in zip(run.eval_perturbations, results, strict=True):
                metrics.add(metric_key("eval", text, "return_mean"), res.mean, report.env_steps)

        checkpointing = _checkpointing(run, run_id, context.states, buffer, state)
        output = execute(run.run_plan(), RunHooks(progress, periodic), checkpointing)
        results, steps = output.evaluations, output.result.env_steps
        by_mode = {run.evaluation.action_modes[0]: results, **output.mode_evaluations}
        for mode, prefix in run.final_prefixes:
            _log_summaries(buffer, prefix, run.eval_perturbations, by_mode[mode], steps)
        _log_summaries(buffer, "grid", run.eval_grid, output.grid_evaluations, steps)
        buffer.add("train/env_steps", steps, steps)
        buffer.add("train/total_episodes", output.result.episodes, steps)
        buffer.close()
        store.set_tags(run_id, numerics_tags(output.result.numerics))
        store.log_text(run_id, _evaluation_csv(results), "evaluation.csv")
        for mode, other in output.mode_evaluations.items():
            store.log_text(run_id, _evaluation_csv(other), f"evaluation_{mode}.csv")
        if output.grid_evaluations:
            grid_csv = _evaluation_csv(output.grid_evaluations)
            store.log_text(run_id, grid_csv, "grid_evaluation.csv")
        with tempfile.TemporaryDirectory() as tmp:
            store.log_artifact(run_id, output.save_checkpoint(Path(tmp) / "checkpoint.pt"))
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
    buffer: MetricBuffer,
    state: dict[str, Any] | None,
) -> Checkpointing | None:
    """Save the cell's training state on the study's schedule, with a marker naming its MLflow
    run, and resume from ``state`` if given. Every metric point logged so far is written to the
    store first: a resumed run recomputes only what comes after its state."""
    if states is None:
        return None
    Path(states.folder).mkdir(parents=True, exist_ok=True)

    def save(engine_state: dict[str, Any]) -> None:
        buffer.sync()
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
        store.log_text(run_id, log_buffer.getvalue(), "run.log")
        if tb is not None:
            store.log_text(run_id, tb, "traceback.txt")
    finally:
        store.terminate(run_id, status)
