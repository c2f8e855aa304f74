"""The study runner: from a plan to exactly one FINISHED MLflow run per grid cell.

Before anything is created, :func:`check_study` refuses an output folder that cannot be made or
written and a store that is damaged, foreign or does not answer (one line each). Then
``run_study`` opens a session (:mod:`gppo.study.session`: the lock on the study's output
folder, one runner per study at a time, so a RUNNING cell it finds at start is stale, left by a
runner that was killed; the study's experiment and parent run), skips cells whose config hash
already has a FINISHED run, soft-deletes the FAILED, KILLED and stale RUNNING runs of the cells
it reruns (so that each cell ends with one run per config), hands the rest to the executor and
closes the parent run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from gppo.errors import UsageError
from gppo.folders import check_writable
from gppo.spec.plan import Plan
from gppo.spec.study_spec import StudySpec
from gppo.study.cell import RunOutcome
from gppo.study.executors import EventSink, Executor
from gppo.study.session import ParentRun, Session, study_session
from gppo.study.states import StatePolicy, read_marker
from gppo.tracking.preflight import check_tracking_store
from gppo.tracking.records import RunRecord, cell_state
from gppo.tracking.store import Store
from gppo.tracking.tags import role_filter, run_arithmetic_mode, study_tags
from gppo.uris import sqlite_path


def check_study(spec: StudySpec) -> None:
    """Check what running ``spec`` writes to, creating nothing: the output folder (made or
    written), the study's MLflow store (:func:`~gppo.tracking.preflight.check_tracking_store`).

    Raises:
        UsageError: one line naming the folder, file or address and the cause.
    """
    check_writable(Path(spec.output), spec.where("output"))
    check_tracking_store(spec.tracking_uri)


def state_policy(spec: StudySpec) -> StatePolicy | None:
    """Where the study's runs save their training states (``<output>/states``) and how often;
    ``None`` when the study saves none (``checkpoint: {every: null}``)."""
    if spec.checkpoint.every is None:
        return None
    folder = str(Path(spec.output).resolve() / "states")
    return StatePolicy(folder, spec.checkpoint.every, spec.checkpoint.seconds)


def existing_study(spec: StudySpec) -> tuple[Store, str] | None:
    """The study's store and experiment id, if both exist; ``None`` otherwise. A sqlite store
    that does not exist yet is not created: looking is not running."""
    db = sqlite_path(spec.tracking_uri)
    if db is not None and not db.exists():
        return None
    store = Store(spec.tracking_uri)
    experiment_id = store.find_experiment(spec.name)
    return None if experiment_id is None else (store, experiment_id)


def statuses(spec: StudySpec, plan: Plan) -> dict[str, str]:
    """Each planned run's state in the study's store, by run name (``new`` if never run)."""
    found = existing_study(spec)
    if found is None:
        return {run.name: "new" for run in plan.runs}
    store, experiment_id = found
    grouped = store.cell_runs(experiment_id)
    return {run.name: cell_state(grouped.get(run.config_hash, []))[0] for run in plan.runs}


def check_arithmetic(spec: StudySpec, plan: Plan) -> None:
    """Refuse to add runs in one arithmetic mode to a study whose results were computed in the
    other: its FINISHED runs, and the runs a saved training state would continue. Creates
    nothing (a store that does not exist yet holds no runs).

    Raises:
        UsageError: names the study's mode, how many runs differ and the first few.
    """
    found = existing_study(spec)
    if found is None:
        return
    states = state_policy(spec)
    continued = set()
    for run in plan.runs:
        marker = read_marker(states.folder, run.config_hash) if states else None
        if marker is not None:
            continued.add(marker.run_id)
    store, experiment_id = found
    other = sorted(
        r.name
        for runs in store.cell_runs(experiment_id).values()
        for r in runs
        if (r.finished or r.run_id in continued) and run_arithmetic_mode(r) != spec.arithmetic
    )
    if other:
        shown = ", ".join(other[:3]) + (f" and {len(other) - 3} more" if len(other) > 3 else "")
        raise UsageError(
            f"{spec.where('arithmetic')}: {spec.arithmetic}, but {len(other)} of the study's "
            f"runs were computed in another arithmetic ({shown}): a study keeps one mode; keep "
            "theirs, or give this one another name"
        )


def saved_steps(spec: StudySpec, plan: Plan) -> dict[str, int]:
    """For each planned run with a saved training state: the env steps it reached, by name."""
    states = state_policy(spec)
    if states is None:
        return {}
    out = {}
    for run in plan.runs:
        marker = read_marker(states.folder, run.config_hash)
        if marker is not None:
            out[run.name] = marker.env_steps
    return out


@dataclass
class StudyResult:
    """What one ``run_study`` call did."""

    skipped: list[str] = field(default_factory=list)
    outcomes: list[RunOutcome] = field(default_factory=list)

    @property
    def failed(self) -> list[RunOutcome]:
        return [o for o in self.outcomes if o.status != "FINISHED"]


def run_study(spec: StudySpec, plan: Plan, executor: Executor, events: EventSink) -> StudyResult:
    """Run every cell of ``plan`` that has no FINISHED run yet; see the module docstring.

    Raises:
        UsageError: :func:`check_study` or :func:`check_arithmetic` refuses the study, or
            another runner holds it.
    """
    result = StudyResult()
    check_study(spec)
    check_arithmetic(spec, plan)
    states = state_policy(spec)
    parent = ParentRun(role_filter("study"), study_tags, spec.name)
    # The executor starts what the runs need once the lock is held: a runner refused because
    # another holds the study starts no worker processes (whose imports, cut short by the
    # refused runner's exit, could write to its closed output).
    with study_session(
        spec.tracking_uri,
        spec.name,
        Path(spec.output),
        "runner",
        parent,
        _end_running_cells,
        executor.prepare,
    ) as session:
        store, experiment_id = session.store, session.experiment_id
        grouped = store.cell_runs(experiment_id)
        by_name: dict[str, list[RunRecord]] = {}
        for runs in grouped.values():
            for r in runs:
                by_name.setdefault(r.name, []).append(r)
        todo = []
        for run in plan.runs:
            if cell_state(grouped.get(run.config_hash, []))[0] == "FINISHED":
                result.skipped.append(run.name)
                continue
            # Unfinished attempts at this cell (FAILED, KILLED, or RUNNING left by a killed
            # runner), under this config or an earlier one, make way for the new run, except
            # the one the cell's saved training state belongs to: that run is continued.
            # FINISHED runs of an earlier config stay: results, selected apart by their hash.
            marker = read_marker(states.folder, run.config_hash) if states else None
            keep = marker.run_id if marker is not None else None
            for stale in by_name.get(run.name, []):
                if not stale.finished and stale.run_id != keep:
                    store.delete(stale.run_id)
            todo.append(run)
        result.outcomes = executor.run(todo, session.context(states, spec.system_metrics), events)
        session.status = "FAILED" if result.failed else "FINISHED"
    return result


def _end_running_cells(session: Session) -> None:
    """An interrupted study: no cell of this session stays RUNNING."""
    for runs in session.store.cell_runs(session.experiment_id).values():
        for r in runs:
            if r.status == "RUNNING":
                session.store.terminate(r.run_id, "KILLED")
