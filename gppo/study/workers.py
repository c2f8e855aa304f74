"""The worker pool: calls run in worker processes, their events streamed back to the parent.

The study runner's local executor (one call per cell) and the tuner (one long-lived call per
worker) both run their work here. Each worker is a fresh process (no state leaks in from the
parent or from another worker), forked from a fork server that has imported what the workers
run, so that a worker starts in a fraction of a second where a spawned one spent seconds of
CPU importing torch and MLflow (:func:`worker_context`). It dies with its parent on Linux;
what it sends to :func:`worker_queue` reaches the parent's ``events`` as it happens; an
interrupt (Ctrl-C, or any exception in the parent) stops the pool so that every worker can
record its run as KILLED (:func:`interrupt_pool`)."""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from gppo.study.parent_death import die_with_parent

T = TypeVar("T")

_updates: Any = None  # the worker's end of the parent's event queue (set by init_worker)

#: What the fork server imports once, before it forks any worker: first the module that ties
#: the server's life to its parent's (:mod:`gppo.study.fork_server`), then the modules whose
#: functions run in workers (cells, calibrations), and two that those import lazily on first
#: use and that cost seconds each: torch's compiler stack (the first optimiser) and MLflow's SQL
#: store (the first sqlite tracking store). A layer above adds its own (the tuner its trials').
WORKER_MODULES = (
    "gppo.study.fork_server",
    "gppo.study.executors",
    "gppo.study.estimate",
    "torch._dynamo",
    "mlflow.store.tracking.sqlalchemy_store",
)


def worker_context(preload: Sequence[str] = WORKER_MODULES) -> multiprocessing.context.BaseContext:
    """The start method of every worker pool: a fork server where the platform has one.

    The server is a fresh process of its own (not a fork of the parent, whose threads and
    torch state a fork would copy), started on first use and kept for the parent's lifetime;
    it imports ``preload`` (:data:`WORKER_MODULES` and what the caller adds) once, when it
    starts, and forks each worker from that clean state. Where
    there is no fork server (Windows), workers are spawned and each imports them itself.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(preload))
    return context


def start_server(preload: Sequence[str] = WORKER_MODULES) -> None:
    """Start the fork server now, so that its imports (seconds of CPU) overlap with what the
    parent does before its first pool (opening the tracking store, planning). Without a fork
    server this does nothing."""
    if worker_context(preload).get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def init_worker(updates: Any, environ: dict[str, str] | None = None) -> None:
    """Worker initializer: keep the event queue, take the parent's environment as it is now;
    on Linux, die with the parent.

    The queue comes through the initializer because a multiprocessing queue can only be handed
    to a process as it starts (no Manager process that a ``kill -9`` would orphan). Asking the
    kernel to SIGKILL the worker when its parent dies means a killed runner leaves no worker
    training an orphaned run: the run stays RUNNING and the next runner reruns it as stale.

    A forked worker inherits the fork server's environment, which is the parent's as it was
    when the server started; ``environ`` brings the parent's as it is when the pool starts, as
    a spawned worker would have it (MLflow and Optuna read their settings from it when used).
    """
    global _updates
    _updates = updates
    if environ is not None:
        os.environ.clear()
        os.environ.update(environ)
    # SIGTERM to the whole process group (systemd, Slurm) reaches the workers too: a worker
    # takes it as the SIGINT its parent would send, and marks its run KILLED.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    die_with_parent()


def worker_queue() -> Any:
    """In a worker started with :func:`init_worker`: its end of the parent's event queue."""
    return _updates


def interrupt_pool(pool: ProcessPoolExecutor, grace: float = 15.0) -> None:
    """Stop a pool whose parent is being interrupted, letting each worker mark its run KILLED.

    Queued calls are cancelled; running workers get SIGINT (a KeyboardInterrupt in the call,
    which records KILLED), ``grace`` seconds to finish that, then SIGKILL.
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


def _drain(updates: Any, events: Callable[[Any], None]) -> None:
    while True:
        try:
            events(updates.get_nowait())
        except queue.Empty:
            return


def run_in_workers(
    calls: Sequence[tuple[Callable[..., T], tuple[Any, ...]]],
    workers: int,
    events: Callable[[Any], None],
    on_done: Callable[[int, Future[T]], None],
    preload: Sequence[str] = WORKER_MODULES,
) -> None:
    """Run each ``(function, args)`` of ``calls`` in a pool of ``workers`` processes, forked
    from a server that has imported ``preload`` (if this call starts it).

    ``events`` hears, in this process, what the workers put on :func:`worker_queue`;
    ``on_done(index, future)`` hears each call end, in the order they end (``future.result()``
    returns its value or raises what it raised, or ``BrokenProcessPool`` if a worker died).
    Returns once every call has ended and every event has been heard; on any exception
    (Ctrl-C included) the pool is interrupted and the exception propagates.
    """
    ctx = worker_context(preload)
    updates = ctx.Queue()
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=init_worker, initargs=(updates, dict(os.environ))
    )
    index = {pool.submit(fn, *args): i for i, (fn, args) in enumerate(calls)}
    pending = set(index)
    try:
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            _drain(updates, events)
            for future in done:
                on_done(index[future], future)
    except BaseException:
        interrupt_pool(pool)
        raise
    pool.shutdown()
    time.sleep(0.1)  # the queue's feeder thread may still be flushing the last events
    _drain(updates, events)
