"""Executors: where the grid's runs execute. Local processes, or tasks on a Ray cluster.

Both take the same :class:`~gppo.study.plan.RunSpec` s and call the same
:func:`~gppo.study.runner.execute_run`, and both report through the same events so that the
runner's display and summary do not care which one ran the work.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

from gppo.errors import UsageError
from gppo.study.cell import RunOutcome, TrackingContext, execute_run
from gppo.study.plan import RunSpec
from gppo.study.spec import StudySpec

#: The install that brings Ray, as the README gives it.
RAY_INSTALL = "pip install -c constraints.txt -e .[ray]"


@dataclass(frozen=True)
class Event:
    """Something the display should show: a run started, progressed or ended."""

    name: str
    kind: str  # "started" | "progress" | "ended"
    done: int = 0
    total: int = 0
    outcome: RunOutcome | None = None


EventSink = Callable[[Event], None]


class Executor(Protocol):
    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]: ...


_updates: Any = None  # the worker's end of the runner's event queue (set by init_worker)


def init_worker(updates: Any) -> None:
    """Worker initializer: keep the event queue; on Linux, die with the runner.

    The queue comes through the initializer because a multiprocessing queue can only be handed
    to a process as it starts (no Manager process that a ``kill -9`` would orphan). Asking the
    kernel to SIGKILL the worker when its parent dies means a killed runner leaves no worker
    training an orphaned run: the run stays RUNNING and the next runner reruns it as stale.
    """
    global _updates
    _updates = updates
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


def worker_queue() -> Any:
    """In a worker started with :func:`init_worker`: its end of the parent's event queue."""
    return _updates


def _local_worker(run: RunSpec, context: TrackingContext) -> RunOutcome:
    """A worker process: one torch thread (set by ``train``), progress into the queue."""
    _updates.put(Event(run.name, "started"))

    def progress(name: str, done: int, total: int) -> None:
        _updates.put(Event(name, "progress", done, total))

    return execute_run(run, context, progress)


class LocalExecutor:
    """Each run in its own process, ``workers`` at a time (spawned: no state leaks in)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1

    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]:
        ctx = multiprocessing.get_context("spawn")
        outcomes: list[RunOutcome] = []
        updates = ctx.Queue()
        pool = ProcessPoolExecutor(
            self.workers, mp_context=ctx, initializer=init_worker, initargs=(updates,)
        )
        runs_of: dict[Future[RunOutcome], RunSpec] = {
            pool.submit(_local_worker, r, context): r for r in runs
        }
        pending = set(runs_of)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                _drain(updates, events)
                for future in done:
                    try:
                        outcome = future.result()
                    except BrokenProcessPool as error:
                        outcome = _worker_died(runs_of[future], error)
                    outcomes.append(outcome)
                    events(Event(outcome.name, "ended", outcome=outcome))
        except BaseException:
            interrupt_pool(pool)
            raise
        pool.shutdown()
        _drain(updates, events)
        return outcomes


def _worker_died(run: RunSpec, error: BrokenProcessPool) -> RunOutcome:
    """The outcome of a run whose worker process died (killed, out of memory, a crash in native
    code). The pool then stops every run it had not finished, so each of them ends FAILED
    this way; the next ``gppo-study run`` runs them again."""
    return RunOutcome(
        run.name,
        run.config_hash,
        "FAILED",
        run_id="",
        seconds=0.0,
        error=f"a worker process died before the run ended ({error})",
    )


def interrupt_pool(pool: ProcessPoolExecutor, grace: float = 15.0) -> None:
    """Stop a pool whose runner is being interrupted, letting each worker mark its run KILLED.

    Queued runs are cancelled; running workers get SIGINT (a KeyboardInterrupt in
    ``execute_run``, which records KILLED), ``grace`` seconds to finish that, then SIGKILL.
    """
    # ProcessPoolExecutor has no public handle on its workers; _processes is stable since 3.2.
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGINT)
    deadline = time.monotonic() + grace
    for proc in processes:
        proc.join(max(deadline - time.monotonic(), 0.0))
        if proc.is_alive():
            proc.kill()


def _drain(updates: Any, events: EventSink) -> None:
    while True:
        try:
            events(updates.get_nowait())
        except queue.Empty:
            return


def make_executor(spec: StudySpec, workers: int | None = None) -> Executor:
    """The executor the study's ``executor`` section names; ``workers`` overrides a local one's.

    Raises:
        UsageError: the study asks for Ray and Ray cannot be imported here.
    """
    section = spec.executor
    if section.kind == "ray":
        require_ray(spec.where("executor.kind"))
        return RayExecutor(section.address, section.resources)
    return LocalExecutor(workers or section.workers)


def require_ray(label: str) -> None:
    """Import Ray now, before anything is started or created, and say plainly if it is absent.

    Raises:
        UsageError: ``<label>: ray: Ray is not installed ...``, with the install that brings it.
    """
    try:
        import ray  # noqa: F401  # only users of this executor need Ray installed
    except ImportError as err:
        if err.name == "ray":
            raise UsageError(
                f"{label}: ray: Ray is not installed in this Python environment "
                f"({sys.executable}); install it with {RAY_INSTALL}"
            ) from None
        raise UsageError(f"{label}: ray: Ray is installed but cannot be imported: {err}") from None


class RayExecutor:
    """Each run as a Ray task on an existing cluster (``ray start --head``, or a real one).

    Tasks ask for one CPU each unless the study's ``resources`` say otherwise; the cluster
    decides where they run. Progress within a run is not
    streamed back (only starts and ends): the MLflow store holds the curves.
    """

    def __init__(self, address: str, resources: Mapping[str, float] | None = None) -> None:
        self.address = address
        # Ray's own keywords go to ray.remote as they are; any other name is a custom resource.
        requested = dict(resources or {})
        self.options: dict[str, Any] = {"num_cpus": requested.pop("num_cpus", 1.0)}
        for key in ("num_gpus", "memory"):
            if key in requested:
                self.options[key] = requested.pop(key)
        if requested:
            self.options["resources"] = requested

    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]:
        import ray  # imported here: only users of this executor need Ray installed

        ray.init(address=self.address, ignore_reinit_error=True, log_to_driver=False)
        task = ray.remote(**self.options)(execute_run)
        refs = {task.remote(run, context): run for run in runs}
        for run in runs:
            events(Event(run.name, "started"))
        outcomes: list[RunOutcome] = []
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
                for ref in ready:
                    run = refs.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as error:  # it raised, or its worker died
                        outcome = _task_failed(run, error)
                    outcomes.append(outcome)
                    events(Event(outcome.name, "ended", outcome=outcome))
                if not ready:
                    time.sleep(0.1)
        except BaseException:
            for ref in refs:
                ray.cancel(ref)
            raise
        return outcomes


def _task_failed(run: RunSpec, error: Exception) -> RunOutcome:
    """The outcome of a Ray task that raised, or whose worker process or node died, instead of
    returning its run's outcome (``execute_run`` records a run's own errors itself)."""
    cause = getattr(error, "cause", None)  # RayTaskError: the exception the task raised
    if isinstance(cause, BaseException):
        text = f"{type(cause).__name__}: {cause}"
    else:
        first = next((line for line in str(error).splitlines() if line.strip()), "")
        text = f"{type(error).__name__}: {first}"
    return RunOutcome(
        run.name, run.config_hash, "FAILED", run_id="", seconds=0.0, error=f"Ray task: {text}"
    )
