"""For tests that start a ``gppo-study`` process and wait on what it does.

A test waits on an observable state (a line in a log, a row in a store, a file), never on a
fixed sleep, with a deadline well under its own time limit and a message saying what did not
happen; a process that ends before the state is reached fails the wait at once, with the tail
of its log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

#: How much of a log a failed wait shows.
LOG_TAIL = 3000


def default_sigint() -> None:
    """Restore SIGINT's default in a child (``preexec_fn``). A process started in the
    background by a shell inherits SIGINT ignored, and Python then never raises
    KeyboardInterrupt; a user's Ctrl-C reaches a foreground command, which is what a test of
    Ctrl-C stands for."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(
    argv: list[str],
    log: Path,
    *,
    stdout: Path | None = None,
    cwd: Path | None = None,
) -> subprocess.Popen[bytes]:
    """``python -m gppo.cli argv`` in its own session (so a test can signal its whole process
    group), unbuffered, with SIGINT at its default.

    Args:
        argv: the command line after ``gppo-study``.
        log: where stderr goes, and stdout too unless ``stdout`` is given.
        stdout: a separate file for stdout.
        cwd: the working directory (default: this process's).
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"}
    with log.open("wb") as err:
        out = stdout.open("wb") if stdout is not None else None
        try:
            return subprocess.Popen(
                [sys.executable, "-m", "gppo.cli", *argv],
                stdout=out if out is not None else err,
                stderr=err if out is not None else subprocess.STDOUT,
                env=env,
                cwd=cwd,
                start_new_session=True,
                preexec_fn=default_sigint,
            )
        finally:
            if out is not None:
                out.close()  # the child keeps its own copies


def tail(log: Path | None) -> str:
    """The end of ``log`` (empty without one)."""
    if log is None or not log.exists():
        return ""
    return log.read_text(errors="replace")[-LOG_TAIL:]


def wait_until(
    condition: Callable[[], bool],
    what: str,
    proc: subprocess.Popen[bytes],
    deadline_s: float,
    log: Path | None = None,
    poll_s: float = 0.05,
) -> None:
    """Poll ``condition()`` until it holds.

    Raises:
        AssertionError: naming ``what``, if ``proc`` ends first or ``deadline_s`` seconds
            pass; with the tail of ``log``.
    """
    end = time.monotonic() + deadline_s
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(
                f"the process ended ({proc.returncode}) before {what}\n{tail(log)}"
            )
        if time.monotonic() > end:
            raise AssertionError(f"{what} did not happen within {deadline_s:.0f} s\n{tail(log)}")
        time.sleep(poll_s)


def kill_group(proc: subprocess.Popen[bytes], sig: signal.Signals = signal.SIGKILL) -> None:
    """Send ``sig`` to the process group of ``proc`` (started by :func:`start_cli`) if it is
    still running; after SIGKILL, reap it."""
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
        if sig == signal.SIGKILL:
            proc.wait(10)


def session_members(sid: int) -> list[int]:
    """The live processes of session ``sid``, from ``/proc/<pid>/stat`` (field 6)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:  # the process ended while we looked
            continue
        # After the command name: state ppid pgrp session ...; zombies need no signal.
        if int(fields[3]) == sid and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members
