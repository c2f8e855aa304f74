"""Running a job: the tuner lock, stale-trial recovery, the parent MLflow run, and the worker
loop (in process or in ``workers`` spawned processes) that keeps the trial count exact."""

from __future__ import annotations

import fcntl
import json
import logging
import multiprocessing
import queue
import time
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import optuna
from optuna.trial import FrozenTrial, Trial, TrialState

from gppo.errors import UsageError
from gppo.folders import check_writable
from gppo.study.cell import TrackingContext, flatten
from gppo.study.executors import init_worker, interrupt_pool, worker_queue
from gppo.study.provenance import git_provenance, package_versions
from gppo.study.runner import study_lock
from gppo.study.stores import check_optuna_storage, check_tracking_store
from gppo.study.tracking import ROLE, TAG_PREFIX, Store
from gppo.study.tuning.job import TuningJob
from gppo.study.tuning.search import (
    GRACE_S,
    HEARTBEAT_S,
    _encoded_start,
    make_sampler,
    open_study,
    used_trials,
)
from gppo.study.tuning.trial import (
    TRIAL_STATE,
    EventSink,
    run_trial,
)

log = logging.getLogger(__name__)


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
    queue = worker_queue()
    return work(job, context, queue.put)


def _run_workers(job: TuningJob, context: TrackingContext, workers: int, events: EventSink) -> None:
    ctx = multiprocessing.get_context("spawn")
    updates = ctx.Queue()
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=init_worker, initargs=(updates,)
    )
    pending: set[Future[int]] = {pool.submit(_worker, job, context) for _ in range(workers)}

    def drain() -> None:
        while True:
            try:
                events(updates.get_nowait())
            except queue.Empty:
                return

    try:
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for future in done:
                future.result()
    except BaseException:
        interrupt_pool(pool)
        raise
    pool.shutdown()
    time.sleep(0.1)  # the queue's feeder thread may still be flushing the last events
    drain()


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


def _parent_run(
    store: Store, experiment_id: str, job: TuningJob, provenance: Mapping[str, str]
) -> str:
    tags = {
        ROLE: "tuning",
        f"{TAG_PREFIX}optuna_study": job.optuna_name,
        f"{TAG_PREFIX}optuna_storage": job.storage,
        f"{TAG_PREFIX}algorithm": job.tuning.algorithm,
        f"{TAG_PREFIX}env": job.tuning.env,
        **{f"{TAG_PREFIX}{k}": v for k, v in provenance.items()},
        **{f"{TAG_PREFIX}version.{k}": v for k, v in package_versions().items()},
    }
    found = f"tags.`{ROLE}` = 'tuning' and tags.`{TAG_PREFIX}optuna_study` = '{job.optuna_name}'"
    name = f"tune/{job.tuning.algorithm}/{job.tuning.env}"
    run_id, new = store.parent_run(experiment_id, found, tags, name)
    if new:
        store.log_batch(run_id, params=flatten("", job.identity()))
        identity = json.dumps(job.identity(), indent=2)
        store.call(store.client.log_text, run_id, identity, "tuning.json")
    return run_id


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
    interrupted before its run could be closed) gets the trial's state. Returns how many
    trials were failed.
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
    open_runs = store.runs(
        experiment_id,
        f"tags.`{ROLE}` = 'trial' and tags.`{TAG_PREFIX}optuna_study` = '{study.study_name}' "
        "and attributes.status = 'RUNNING'",
    )
    for run in open_runs:
        state = states.get(run.data.tags.get(f"{TAG_PREFIX}trial", ""), "FAIL")
        if state in _MLFLOW_STATUS:
            store.call(store.client.set_tag, run.info.run_id, TRIAL_STATE, state)
            store.call(store.client.set_terminated, run.info.run_id, _MLFLOW_STATUS[state])
    return sum(states.get(str(n)) == "FAIL" for n in before)


def check_tuning(job: TuningJob, export: Path | None = None) -> None:
    """Check what tuning ``job`` writes to, creating nothing: the study's output folder and the
    figures' folder in it, the folder of ``export`` (the ``--export`` file), the MLflow store
    and the Optuna storage (:mod:`gppo.study.stores`; a sqlite file not made yet needs a
    folder that can be made).

    Raises:
        UsageError: one line naming the folder, file or address and the cause.
    """
    check_writable(job.output, job.where("output"))
    check_writable(figures_folder(job), job.where("output"))
    if export is not None:
        if export.is_dir():
            raise UsageError(f"--export {export}: is a folder, not a file")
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
    # Opened before the lock, which creates the output folder: a store that cannot be used
    # leaves nothing behind.
    store = Store(job.tracking_uri)
    with study_lock(job.output, "tuner"):
        study = open_study(job)
        if not study.get_trials(deepcopy=False):
            for start in job.tuning.start_from:
                study.enqueue_trial(_encoded_start(job.tuning, start), skip_if_exists=True)
        experiment_id = store.study_experiment(job.study, job.output)
        provenance = {**git_provenance(), "study": job.study}
        parent = _parent_run(store, experiment_id, job, provenance)
        recovered = recover_stale(study, store, experiment_id)
        before = used_trials(study)
        if on_start is not None:
            on_start(before)
        context = TrackingContext(store.uri, experiment_id, parent, provenance)
        status = "KILLED"
        try:
            if workers <= 1:
                work(job, context, sink)
            else:
                _run_workers(job, context, workers, sink)
            status = "FINISHED"
        finally:
            store.call(store.client.set_terminated, parent, status)
        trials = study.get_trials()
        return TuningResult(
            job.optuna_name, job.storage, trials, used_trials(study) - before, recovered
        )
