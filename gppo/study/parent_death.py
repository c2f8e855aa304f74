"""Ask the kernel to SIGKILL this process when the process that started it dies (Linux only).

The worker pool's processes use it (:func:`gppo.study.workers.init_worker`, and the fork server
through :mod:`gppo.study.fork_server`), so that a runner killed with ``kill -9`` leaves nothing of
its own still training. It imports nothing heavy: the fork server calls it before its imports.
"""

from __future__ import annotations

import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """SIGKILL this process when its parent dies; does nothing where the kernel has no such
    request (anything but Linux)."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
