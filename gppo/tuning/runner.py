"""Running a job: a session (:mod:`gppo.study.session`: the tuner lock, the parent MLflow run),
stale-trial recovery, and the worker loop (in process or in ``workers`` spawned processes,
:mod:`gppo.study.workers`) that keeps the trial count exact."""

from __future__ import annotations

import fcntl
import json
import logging
import time
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, Trial, TrialState

from gppo.errors import UsageError
from gppo.folders import check_writable
from gppo.study.session import ParentRun, TrackingContext, study_session
from gppo.study.workers import WORKER_MODULES, run_in_workers, start_server, worker_queue
from gppo.tracking.preflight import check_optuna_storage, check_tracking_store
from gppo.tracking.store import Store
from gppo.tracking.tags import TRIAL_STATE, flatten, role_filter, run_tag, tuning_tags
from gppo.tuning.job import TuningJob
from gppo.tuning.search import (
    GRACE_S,
    HEARTBEAT_S,
    _encoded_start,
    make_sampler,
    open_study,
    used_trials,
)
from gppo.tuning.trial import EventSink, run_trial

log = logging.getLogger(__name__)

#: What the fork server imports before it forks a tuning worker: the study's workers' modules
#: and the trials' (this one, Optuna with it).
TUNING_WORKER_MODULES = (*WORKER_MODULES, "gppo.tuning.runner")


class _CreationLock:
    """An exclusive file lock held from "count the trials" until the next trial exists."""

    def __init__(self, path: Path) -> None:
        self.handle = path.open("a+")
        fcntl.flock(self.handle, fcntl.LOCK_EX)

    def release(self) -> None:
        if not self.handle.closed:
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()


def work(job: TuningJob, context: TrackingContext, events: EventSink) -> int:
    """One worker: run trials until the study has ``trials`` of them; returns how many it ran.

    Counting the trials and creating the next one happen under a file lock shared by all the
    job's workers, released as soon as the trial exists (it then counts as RUNNING).
    """
    study = open_study(job)
    ran = 0
    while True:
        lock = _CreationLock(job.output / ".tune-trials.lock")
        try:
            if used_trials(study) >= job.tuning.trials:
                return ran
            study.sampler = make_sampler(job.tuning, len(study.get_trials(deepcopy=False)))

            def objective(trial: Trial, lock: _CreationLock = lock) -> float:
                lock.release()
                return run_trial(job, context, trial, events)

            # catch: a failing trial is recorded FAIL and the search goes on.
            study.optimize(objective, n_trials=1, catch=(Exception,), gc_after_trial=False)
            ran += 1
        finally:
            lock.release()


def _worker(job: TuningJob, context: TrackingContext) -> int:
    """A spawned worker process: events into the parent's queue."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return work(job, context, worker_queue().put)


def _run_workers(job: TuningJob, context: TrackingContext, workers: int, events: EventSink) -> None:
    """``workers`` processes (:mod:`gppo.study.workers`), each running trials until the study
    has its count; a worker that raises stops them all."""
    calls: list[tuple[Callable[..., int], tuple[Any, ...]]] = [(_worker, (job, context))] * workers

    def ended(index: int, future: Future[int]) -> None:
        future.result()  # re-raises what a worker raised

    run_in_workers(calls, workers, events, ended, TUNING_WORKER_MODULES)


# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuningResult:
    """How the search stands after a ``tune`` call."""

    optuna_name: str
    storage: str
    trials: list[FrozenTrial]
    ran: int
    recovered: int

    @property
    def best(self) -> FrozenTrial | None:
        done = [t for t in self.trials if t.state == TrialState.COMPLETE and t.value is not None]
        return max(done, key=lambda t: (t.value, -t.number)) if done else None


def _parent_run(job: TuningJob) -> ParentRun:
    """The search's parent run: found by its Optuna study, made with its tags."""

    def tags(provenance: Mapping[str, str]) -> Mapping[str, str]:
        t = job.tuning
        return tuning_tags(job.optuna_name, job.storage, t.algorithm, t.env, provenance)

    found = role_filter("tuning", optuna_study=job.optuna_name)
    return ParentRun(found, tags, f"tune/{job.tuning.algorithm}/{job.tuning.env}")


#: How a trial's final Optuna state shows as an MLflow run status.
_MLFLOW_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}


def recover_stale(
    study: optuna.Study, store: Store, experiment_id: str, wait_s: float = GRACE_S + HEARTBEAT_S
) -> int:
    """Fail trials left RUNNING by a dead process, and end the MLflow runs left RUNNING.

    A trial's heartbeat must be older than the grace period before Optuna fails it, so this
    waits up to ``wait_s`` for recently killed ones; trials still beating belong to live
    workers elsewhere and are left alone. Then every trial run of this search that MLflow
    still shows RUNNING while its trial has ended (killed by a heartbeat just now, or
    interrupted before its run could be closed), and the run of every trial failed just now,
    gets the trial's state. Returns how many trials were failed.
    """

    def running() -> list[FrozenTrial]:
        return [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]

    before = {t.number for t in running()}
    deadline = time.monotonic() + (wait_s if before else 0)
    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        if not running() or time.monotonic() >= deadline:
            break
        time.sleep(0.5)
    states = {str(t.number): t.state.name for t in study.get_trials(deepcopy=False)}
    failed_now = {str(n) for n in before if states.get(str(n)) == "FAIL"}
    # Runs still RUNNING, and the runs of the trials failed just now whatever MLflow shows: a
    # worker killed after closing its run FINISHED but before Optuna heard the trial complete
    # left a FINISHED run under a trial that Optuna has now failed.
    runs = store.runs(experiment_id, role_filter("trial", optuna_study=study.study_name))
    for run in runs:
        trial = run_tag(run, "trial")
        state = states.get(trial, "FAIL")
        stale = run.status == "RUNNING" or (
            trial in failed_now and run.status != _MLFLOW_STATUS["FAIL"]
        )
        if stale and state in _MLFLOW_STATUS:
            store.set_tags(run.run_id, {TRIAL_STATE: state})
            store.terminate(run.run_id, _MLFLOW_STATUS[state])
    return len(failed_now)


def check_tuning(job: TuningJob, export: Path | None = None, replace: bool = False) -> None:
    """Check what tuning ``job`` writes to, creating nothing: the study's output folder and the
    figures' folder in it, the folder of ``export`` (the ``--export`` file, which must not
    exist yet unless ``replace``: it could be the study file itself), the MLflow store and the
    Optuna storage (:mod:`gppo.tracking.preflight`; a sqlite file not made yet needs a folder that
    can be made).

    Raises:
        UsageError: one line naming the folder, file or address and the cause.
    """
    check_writable(job.output, job.where("output"))
    check_writable(figures_folder(job), job.where("output"))
    if export is not None:
        if export.is_dir():
            raise UsageError(f"--export {export}: is a folder, not a file")
        if export.exists() and not replace:
            raise UsageError(
                f"--export {export}: the file exists; give another path, or --force to replace it"
            )
        check_writable(export.parent, f"--export {export}")
    check_tracking_store(job.tracking_uri)
    check_optuna_storage(job.storage)


def figures_folder(job: TuningJob) -> Path:
    """Where ``tune`` writes the search's figures: ``<output>/report/tuning``."""
    return job.output / "report" / "tuning"


def run_tuning(
    job: TuningJob,
    workers: int = 1,
    events: EventSink | None = None,
    on_start: Callable[[int], None] | None = None,
) -> TuningResult:
    """Run the trials the job still lacks (see the module docstring); returns where it stands.

    Args:
        job: the search.
        workers: trials at a time (1: in this process).
        events: hears each trial start, periodic evaluation and end.
        on_start: hears, before the first trial, how many trials of the budget the search had
            already used (those of earlier calls, after stale ones were failed).

    Raises:
        UsageError: :func:`check_tuning` refuses the job, another ``tune`` holds the study, or
            the storage cannot be opened.
    """
    sink = events or (lambda event: None)
    check_tuning(job)
    if workers > 1:
        start_server(TUNING_WORKER_MODULES)  # its imports overlap with opening the stores
    opened: list[optuna.Study] = []

    def open_search() -> None:  # under the lock: the start trials are enqueued once
        study = open_study(job)
        if not study.get_trials(deepcopy=False):
            for start in job.tuning.start_from:
                study.enqueue_trial(_encoded_start(job.tuning, start), skip_if_exists=True)
        opened.append(study)

    with study_session(
        job.tracking_uri, job.study, job.output, "tuner", _parent_run(job), prepare=open_search
    ) as session:
        (study,) = opened
        store = session.store
        if session.parent_is_new:
            store.log_batch(session.parent_run_id, params=flatten("", job.identity()))
            identity = json.dumps(job.identity(), indent=2)
            store.log_text(session.parent_run_id, identity, "tuning.json")
        recovered = recover_stale(study, store, session.experiment_id)
        before = used_trials(study)
        if on_start is not None:
            on_start(before)
        context = session.context()
        if workers <= 1:
            work(job, context, sink)
        else:
            _run_workers(job, context, workers, sink)
        session.status = "FINISHED"
    trials = study.get_trials()
    return TuningResult(
        job.optuna_name, job.storage, trials, used_trials(study) - before, recovered
    )
