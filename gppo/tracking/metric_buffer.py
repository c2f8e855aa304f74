"""A run's metrics on their way into the store: batched, written off the training thread, and
never written twice when a killed run is resumed.

A single ``log_metric`` costs ~24 ms on sqlite, a batch of 200 ~45 ms, so :class:`MetricBuffer`
collects points and a writer thread logs them in batches of up to 1000; :class:`RunTracker` is
the engine's progress callback that feeds one.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Mapping

from gppo.algorithms.progress import Progress
from gppo.tracking.records import MetricPoint
from gppo.tracking.store import Store
from gppo.tracking.tags import metric_key


class MetricBuffer:
    """Collects metrics for one run and writes them in batches, off the training thread.

    A batch is handed to a writer thread when ``max_items`` are waiting or ``max_seconds`` have
    passed since the last one, so training does not wait for sqlite; the writer retries a
    locked store (:meth:`Store.call`). :meth:`close` hands over the rest and waits until every
    point is written, re-raising a write that failed for good: metrics are delayed, never lost
    without the run failing.
    """

    def __init__(
        self,
        store: Store,
        run_id: str,
        max_items: int = 900,
        max_seconds: float = 10.0,
        already_logged: Mapping[str, tuple[int, int]] | None = None,
    ) -> None:
        self.store, self.run_id = store, run_id
        self.max_items, self.max_seconds = max_items, max_seconds
        # A resumed run recomputes, bit for bit, points it logged before it was killed: per key
        # (last step logged, points at that step), the points to drop (logged_points).
        self._skip = dict(already_logged or {})
        self._seen_at_last: dict[str, int] = {}
        self.pending: list[MetricPoint] = []
        self.last_flush = time.monotonic()
        self.logged = 0
        self._last: dict[str, tuple[int, int]] = {}  # key -> (step, timestamp) last added
        self._batches: queue.Queue[list[MetricPoint] | None] = queue.Queue()
        self._error: BaseException | None = None
        self._writer: threading.Thread | None = None

    def add(self, key: str, value: float, step: int) -> None:
        """Queue one point. MLflow keeps one point per (key, timestamp, step, value): episodes
        that end at the same env step with equal returns would collapse into one, so a repeated
        (key, step) gets a later timestamp, a millisecond at a time. A point the run logged
        before it was resumed is dropped (``already_logged``)."""
        if key in self._skip:
            last_step, count = self._skip[key]
            if step < last_step:
                return
            if step == last_step:
                seen = self._seen_at_last.get(key, 0)
                if seen < count:
                    self._seen_at_last[key] = seen + 1
                    return
            del self._skip[key]
        stamp = int(time.time() * 1000)
        last_step, last_stamp = self._last.get(key, (-1, -1))
        if last_step == step and stamp <= last_stamp:
            stamp = last_stamp + 1
        self._last[key] = (step, stamp)
        self.pending.append(MetricPoint(key, float(value), stamp, int(step)))
        if (
            len(self.pending) >= self.max_items
            or time.monotonic() - self.last_flush >= self.max_seconds
        ):
            self.flush()

    def flush(self) -> None:
        """Hand the waiting points to the writer thread (started on first use)."""
        if self._error is not None:
            raise self._error
        if self.pending:
            if self._writer is None:
                self._writer = threading.Thread(
                    target=self._write, daemon=True, name=f"mlflow-writer-{self.run_id[:8]}"
                )
                self._writer.start()
            self._batches.put(self.pending)
            self.logged += len(self.pending)
            self.pending = []
        self.last_flush = time.monotonic()

    def sync(self) -> None:
        """Write everything added so far and wait until it is in the store (the writer goes on):
        a resumable state may only be saved once the points logged before it are durable,
        since a resumed run does not recompute them."""
        self.flush()
        self._batches.join()
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        """Write everything still waiting and wait for the writer to finish."""
        self.flush()
        if self._writer is not None:
            self._batches.put(None)
            self._writer.join()
            self._writer = None
        if self._error is not None:
            raise self._error

    def _write(self) -> None:
        while (batch := self._batches.get()) is not None:
            if self._error is None:
                try:
                    self.store.log_batch(self.run_id, batch)
                except BaseException as err:  # kept for close() to re-raise
                    self._error = err
            self._batches.task_done()
        self._batches.task_done()  # the closing None


def logged_points(store: Store, run_id: str) -> dict[str, tuple[int, int]]:
    """Per metric key of a run: the last step logged and how many points it has at that step.

    Each key's points are logged in step order, and a batch is written whole or not at all, so
    what a killed run left is, per key, a prefix of what its resumed run recomputes: this says
    exactly where each prefix ends.
    """
    run = store.get_run(run_id)
    out: dict[str, tuple[int, int]] = {}
    for key in run.metrics if run is not None else ():
        history = store.metric_history(run_id, key)
        last = max(m.step for m in history)
        out[key] = (last, sum(1 for m in history if m.step == last))
    return out


class RunTracker:
    """The engine's progress callback for one child run: training curves into MLflow.

    Logged against env steps: every finished training episode's return and length
    (``train/episode_return``, ``train/episode_length``, stepped at the env step where the
    episode ended) and every update metric (losses, KL, SPS, GPPO's uncertainty and
    calibration) under its own name, plus ``train/episodes``.
    """

    def __init__(self, buffer: MetricBuffer) -> None:
        self.buffer = buffer

    def __call__(self, progress: Progress, /) -> None:
        for ret, length, step in zip(
            progress.episode_returns, progress.episode_lengths, progress.episode_steps, strict=True
        ):
            self.buffer.add("train/episode_return", ret, step)
            self.buffer.add("train/episode_length", length, step)
        self.buffer.add("train/episodes", progress.episodes, progress.env_steps)
        for key, value in progress.metrics.items():
            if value == value:  # NaN (e.g. explained variance of constant targets) is skipped
                self.buffer.add(metric_key(key), value, progress.env_steps)
