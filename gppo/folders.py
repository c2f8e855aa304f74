"""Whether a folder can take the files a command is about to write, asked before it starts.

A command that writes (a study's output, a report, a training run) checks its folders first, so
that a folder that cannot be made is one line and exit code 2 before anything is printed or
created, not a traceback after minutes of work.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from gppo.errors import UsageError

#: Name prefix of the empty folder made and removed at once to prove a folder writable.
PROBE_PREFIX = ".gppo-write-probe-"


def check_writable(path: Path, label: str) -> None:
    """Refuse ``path`` unless it is a folder that can be written, or one that can be made.

    The nearest existing folder on the way to ``path`` must take a new entry: an empty folder
    is made in it and removed at once. Asking the file system is the only answer that holds
    everywhere (as root, ``os.access`` says yes to ``/proc``, which refuses every new folder);
    where it refuses, nothing is left behind.

    Args:
        path: the folder a command will create (with its parents) or write into.
        label: what the folder is, for the message (``study.yaml: output``, ``--out``).

    Raises:
        UsageError: one line naming ``label``, the folder and the cause.
    """
    folder = Path(os.path.abspath(path))
    existing = folder
    while not os.path.lexists(existing):
        existing = existing.parent
    verb = "write to" if existing == folder else "create"
    if not existing.exists():
        raise UsageError(f"{label}: cannot {verb} {folder}: {existing} is a broken symbolic link")
    if existing == folder and not existing.is_dir():
        raise UsageError(f"{label}: {folder} is a file, not a folder")
    if not existing.is_dir():
        raise UsageError(f"{label}: cannot {verb} {folder}: {existing} is a file")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=PROBE_PREFIX, dir=existing))
    except OSError as err:
        where = "" if existing == folder else f" (making a folder in {existing} failed)"
        raise UsageError(f"{label}: cannot {verb} {folder}: {err.strerror or err}{where}") from None
