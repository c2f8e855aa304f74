"""The worker pool: calls run in spawned processes, their events streamed back to the parent.

The study runner's local executor (one call per cell) and the tuner (one long-lived call per
worker) both run their work here. Each worker is a fresh spawned process (no state leaks in)
that dies with its parent on Linux; what it sends to :func:`worker_queue` reaches the parent's
``events`` as it happens; an interrupt (Ctrl-C, or any exception in the parent) stops the pool
so that every worker can record its run as KILLED (:func:`interrupt_pool`).
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

T = TypeVar("T")

_updates: Any = None  # the worker's end of the parent's event queue (set by init_worker)


def init_worker(updates: Any) -> None:
    """Worker initializer: keep the event queue; on Linux, die with the parent.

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
) -> None:
    """Run each ``(function, args)`` of ``calls`` in a pool of ``workers`` spawned processes.

    ``events`` hears, in this process, what the workers put on :func:`worker_queue`;
    ``on_done(index, future)`` hears each call end, in the order they end (``future.result()``
    returns its value or raises what it raised, or ``BrokenProcessPool`` if a worker died).
    Returns once every call has ended and every event has been heard; on any exception
    (Ctrl-C included) the pool is interrupted and the exception propagates.
    """
    ctx = multiprocessing.get_context("spawn")
    updates = ctx.Queue()
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=init_worker, initargs=(updates,)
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
