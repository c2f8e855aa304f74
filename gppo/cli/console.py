"""The command line's two streams: results on stdout, errors on stderr, and the few words
they share (durations, status lines)."""

from __future__ import annotations

import sys
from typing import Any

from rich.console import Console

# No markup (labels contain brackets), no wrapping (an error is one line, whatever the width).
out = Console(
    highlight=False, markup=False, soft_wrap=True, width=None if sys.stdout.isatty() else 160
)

err = Console(stderr=True, highlight=False, markup=False, soft_wrap=True)


def watched() -> bool:
    """Whether stdout is a terminal, where someone watches a live display. Asked of the stream
    itself: rich counts FORCE_COLOR (set in many CI setups) as a terminal, and a live display
    written to a log file is a heap of cursor movements."""
    return sys.stdout.isatty()


def duration(seconds: float | None) -> str:
    """``42s``, ``7m05s``, ``3h20m``, ``2d04h``; ``unknown`` for ``None``."""
    if seconds is None:
        return "unknown"
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def status_line(now: Any, what: str) -> str:
    return (
        f"status: {now.finished} finished, {now.running} running, {now.failed} failed, "
        f"{now.remaining} remaining of {now.total} {what}; elapsed {duration(now.elapsed)}, "
        f"ETA {duration(now.eta)}"
    )
