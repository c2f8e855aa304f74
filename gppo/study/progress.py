"""Where a study or a search stands while it runs, from the events its runner sends: how many
runs (or trials) finished, are running, failed or remain, and an estimate of the time left.

The CLI shows this live on a terminal and as plain status lines when nobody watches one (a
file, a pipe, CI); :func:`every` calls such a line at a fixed interval from a thread of its own,
so that it comes even while no event does (a long run, a Ray task, which reports no progress).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # types only: importing them loads the engine
    from gppo.study.executors import Event

Clock = Callable[[], float]


class TrialStateEvent(Protocol):
    """What :class:`TuningProgress` reads of a trial event (``gppo.tuning.trial``): the
    trial's number and its state (``None``: started; ``EVALUATED``; or how it ended)."""

    @property
    def number(self) -> int: ...

    @property
    def state(self) -> str | None: ...


@dataclass(frozen=True)
class Standing:
    """Counts at one moment, and the time taken and left (``eta`` ``None``: nothing to go by).

    ``total`` is what this call set out to do (runs not finished before it; trials the budget
    still allowed), so ``finished + running + failed + remaining == total``.
    """

    finished: int
    running: int
    failed: int
    remaining: int
    total: int
    elapsed: float
    eta: float | None


def _eta(elapsed: float, done: float, total: float) -> float | None:
    """Time left if the rest goes at the pace so far (``done`` of ``total`` in ``elapsed``)."""
    if done <= 0:
        return None
    return max(elapsed * (total - done) / done, 0.0)


class StudyProgress:
    """A study's standing from the executor's events (started, progress, ended).

    Safe to read from another thread than the one that feeds it (a status line's timer).
    """

    def __init__(self, names: Sequence[str], clock: Clock = time.monotonic) -> None:
        self.state = {name: "queued" for name in names}
        self.progress: dict[str, tuple[int, int]] = {}
        self.clock = clock
        self.started = clock()
        self._lock = threading.Lock()

    def update(self, event: Event) -> None:
        """Take in one event."""
        with self._lock:
            if event.kind == "started":
                self.state[event.name] = "running"
            elif event.kind == "progress":
                self.progress[event.name] = (event.done, event.total)
            elif event.outcome is not None:
                self.state[event.name] = event.outcome.status

    def running(self) -> list[tuple[str, int, int, float]]:
        """``(name, done, total, fraction done)`` of each running run, in the plan's order."""
        with self._lock:
            out = []
            for name, state in self.state.items():
                if state == "running":
                    done, total = self.progress.get(name, (0, 0))
                    out.append((name, done, total, min(done / max(total, 1), 1.0)))
            return out

    def standing(self) -> Standing:
        """The counts now; the ETA counts the running runs' done fractions as done work."""
        running = self.running()
        with self._lock:
            states = list(self.state.values())
        finished = sum(s == "FINISHED" for s in states)
        failed = sum(s in ("FAILED", "KILLED") for s in states)
        elapsed = self.clock() - self.started
        done = finished + failed + sum(fraction for *_, fraction in running)
        return Standing(
            finished,
            len(running),
            failed,
            len(states) - finished - failed - len(running),
            len(states),
            elapsed,
            _eta(elapsed, done, len(states)),
        )


class TuningProgress:
    """A search's standing from its trial events (started, evaluated, ended).

    Counts the trials of this call: ``total`` is the budget left when it began (``trials``
    until :meth:`resumed` says how many earlier calls used). Safe to read from another thread.
    """

    def __init__(self, trials: int, clock: Clock = time.monotonic) -> None:
        self.trials = trials
        self.used_before = 0
        self.running: set[int] = set()
        self.finished = 0
        self.failed = 0
        self.clock = clock
        self.started = clock()
        self._lock = threading.Lock()

    def resumed(self, used: int) -> None:
        """Hear how many trials of the budget the search had used before this call."""
        with self._lock:
            self.used_before = used

    def update(self, event: TrialStateEvent) -> None:
        """Take in one trial event."""
        with self._lock:
            if event.state is None:
                self.running.add(event.number)
            elif event.state != "EVALUATED":
                self.running.discard(event.number)
                if event.state == "FAIL":
                    self.failed += 1
                else:  # COMPLETE, PRUNED
                    self.finished += 1

    def standing(self) -> Standing:
        """The counts now; the ETA goes by the trials ended so far."""
        with self._lock:
            total = max(self.trials - self.used_before, 0)
            ended = self.finished + self.failed
            running = len(self.running)
            elapsed = self.clock() - self.started
            return Standing(
                self.finished,
                running,
                self.failed,
                max(total - ended - running, 0),
                total,
                elapsed,
                _eta(elapsed, ended, total),
            )


@contextmanager
def every(seconds: float, call: Callable[[], None]) -> Iterator[None]:
    """Run the block while ``call()`` runs every ``seconds`` from a daemon thread; the thread
    stops (after a call in progress) when the block ends, however it ends."""
    if not (seconds > 0 and math.isfinite(seconds)):
        raise ValueError(f"an interval must be a positive number of seconds, got {seconds}")
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(seconds):
            call()

    thread = threading.Thread(target=loop, name="status-line", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
