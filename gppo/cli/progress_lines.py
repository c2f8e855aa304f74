"""What the commands print while they work: a training run's progress lines, a study's live
table on a terminal or plain lines elsewhere, a tuning trial's line."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from gppo.cli.console import duration, err, out, status_line

if TYPE_CHECKING:
    from gppo.algorithms import Budget, Progress


class ProgressPrinter:
    """Prints one progress line at most every ``interval`` seconds (and at the end)."""

    def __init__(self, label: str, budget: Budget, interval: float = 5.0) -> None:
        self.label, self.budget, self.interval = label, budget, interval
        self.recent: deque[float] = deque(maxlen=10)
        self.started = self.last = time.perf_counter()

    def __call__(self, progress: Progress) -> None:
        self.recent.extend(progress.episode_returns)
        now = time.perf_counter()
        done = progress.env_steps if self.budget.unit == "steps" else progress.episodes
        if now - self.last < self.interval and done < self.budget.amount:
            return
        self.last = now
        fraction = min(done / self.budget.amount, 1.0)
        eta = (now - self.started) * (1 - fraction) / max(fraction, 1e-9)
        ret = f"{sum(self.recent) / len(self.recent):9.1f}" if self.recent else "        -"
        out.print(
            f"[{self.label}] {done:>9,}/{self.budget.amount:,} {self.budget.unit}  "
            f"episodes {progress.episodes:>6,}  return(last {len(self.recent)}) {ret}  "
            f"{progress.metrics.get('sps', 0.0):7,.0f} steps/s  ETA {eta:5.0f}s"
        )


class LiveDisplay:
    """The runner's live view: counts of done/running/failed runs, each run's progress, ETA."""

    def __init__(self, names: Sequence[str]) -> None:
        from gppo.study.progress import StudyProgress

        self.tracker = StudyProgress(names)

    def __call__(self, event: Any) -> None:
        self.tracker.update(event)
        if event.kind == "ended" and event.outcome.status != "FINISHED":
            err.print(f"run {event.name} {event.outcome.status}: {event.outcome.error}")

    def render(self) -> Any:
        from rich.table import Table

        now = self.tracker.standing()
        eta = float("nan") if now.eta is None else now.eta
        table = Table(
            title=f"{now.finished} finished, {now.running} running, {now.failed} failed, "
            f"{now.remaining} queued of {now.total}; "
            f"elapsed {now.elapsed:.0f}s, ETA {eta:.0f}s"
        )
        table.add_column("running run")
        table.add_column("progress", justify="right")
        for name, done, total, fraction in self.tracker.running():
            table.add_row(name, f"{done:,}/{total:,} ({100 * fraction:.0f}%)")
        return table


class PlainProgress:
    """The runner's progress as plain lines, for a stdout nobody watches live (a file, a pipe,
    CI): a line when a run starts, one when it ends, and :meth:`status` lines."""

    def __init__(self, names: Sequence[str]) -> None:
        from gppo.study.progress import StudyProgress

        self.tracker = StudyProgress(names)

    def __call__(self, event: Any) -> None:
        self.tracker.update(event)
        if event.kind == "started":
            out.print(f"started {event.name}")
        elif event.kind == "ended":
            outcome = event.outcome
            returns = ", ".join(f"{k} {v:.1f}" for k, v in outcome.final_returns.items())
            result = f", final return {returns}" if returns else ""
            error = f": {outcome.error}" if outcome.error else ""
            out.print(
                f"ended {outcome.name}: {outcome.status} in {duration(outcome.seconds)}"
                f"{result}{error}"
            )

    def status(self) -> None:
        out.print(status_line(self.tracker.standing(), "runs"))


def trial_line(event: Any) -> str:
    params = ", ".join(
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in event.params.items()
    )
    if event.state is None:
        return f"trial {event.number} started: {params}"
    if event.state == "EVALUATED":
        return f"  trial {event.number} {event.note}: {event.value:.4g}"
    value = "" if event.value is None else f" objective {event.value:.4g}"
    note = f" ({event.note})" if event.note else ""
    return f"trial {event.number} {event.state}{value} in {event.seconds:.0f}s{note}"
