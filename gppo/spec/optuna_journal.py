"""An Optuna journal file as a search's storage, with heartbeats, for many workers on one host.

Optuna's FAQ advises against sqlite for parallel optimisation (its writers lock the whole
file); a journal file (:class:`optuna.storages.JournalStorage` on
:class:`optuna.storages.journal.JournalFileBackend`) appends one JSON line per operation under a
file lock and replays the file to read it. ``tuning.storage`` or ``--storage`` names one as a
plain path (no ``://``); ``gppo-study tune --workers N`` picks ``<output>/optuna.journal`` by
itself for ``N`` above :data:`JOURNAL_WORKERS` (:func:`default_storage`).

Heartbeats: in Optuna 5.1 only the RDB storage implements them (``JournalStorage`` is no
``BaseHeartbeat``, so ``fail_stale_trials`` passes it by), and they are what fails the trial of a
killed worker so that it is run again.
:class:`~gppo.tuning.journal_storage.HeartbeatJournalStorage` adds them with Optuna's
own machinery: while a trial runs, Optuna's heartbeat thread touches
``<journal>.heartbeats/<trial id>`` every ``interval`` seconds, and a RUNNING trial whose file
is older than ``grace`` seconds (or, before its first beat, whose start is) is stale. Optuna's
``fail_stale_trials`` (called by the tuner at start and by ``optimize`` before each trial) then
fails it, as with sqlite. File times are the host's clock: one host, as the journal file itself.

This module only names and checks journal files (it imports no Optuna, so a study file is
validated without it); the storage is in :mod:`gppo.tuning.journal_storage`.
"""

from __future__ import annotations

import os
from pathlib import Path

from gppo.errors import UsageError
from gppo.folders import check_writable

#: ``--workers`` above this picks a journal file by default (sqlite up to it).
JOURNAL_WORKERS = 2
#: The default storages' file names in a study's output folder.
SQLITE_NAME, JOURNAL_NAME = "optuna.db", "optuna.journal"
#: Names that say "sqlite": refused as a journal path (the user meant ``sqlite:///``).
_SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3")
_SQLITE_HEADER = b"SQLite format 3\x00"


def is_journal(storage: str) -> bool:
    """Whether ``storage`` names a journal file (a path) rather than a database URL."""
    return "://" not in storage


def default_storage(output: Path, workers: int) -> str:
    """The search's storage when neither the study file nor ``--storage`` names one.

    A search already in ``<output>`` stays where it is (a rerun resumes it, whatever the worker
    count); a new one goes to a journal file for more than :data:`JOURNAL_WORKERS` workers, to
    sqlite otherwise.
    """
    sqlite, journal = output / SQLITE_NAME, output / JOURNAL_NAME
    if journal.is_file() and not sqlite.is_file():
        return str(journal)
    if sqlite.is_file() and not journal.is_file():
        return f"sqlite:///{sqlite.as_posix()}"
    if workers > JOURNAL_WORKERS:
        return str(journal)
    return f"sqlite:///{sqlite.as_posix()}"


def journal_path_problem(text: str) -> str | None:
    """Why ``text`` cannot name a journal file from its spelling alone (``None``: it can)."""
    if not text.strip():
        return "is empty"
    if Path(text).suffix.lower() in _SQLITE_SUFFIXES:
        return (
            f"names a sqlite file: write sqlite:///{text} for sqlite, or a journal file such as "
            "optuna.journal"
        )
    return None


def check_journal(path: Path, where: str) -> None:
    """Check a journal file before it is opened, creating nothing: an existing one must be a
    writable file and not a sqlite database; a new one needs a folder that can be made.

    Raises:
        UsageError: one line naming the file and the cause.
    """
    problem = journal_path_problem(str(path))
    if problem is not None:
        raise UsageError(f"{where} {path}: {problem}")
    if path.is_dir():
        raise UsageError(f"{where} {path}: is a folder, not an Optuna journal file")
    if path.exists():
        try:
            with path.open("rb") as handle:
                head = handle.read(len(_SQLITE_HEADER))
        except OSError as err:
            raise UsageError(f"{where} {path}: cannot be read ({err.strerror})") from None
        if head == _SQLITE_HEADER:
            raise UsageError(
                f"{where} {path}: is a sqlite database, not a journal: write sqlite:///{path}"
            )
        if not os.access(path, os.W_OK):
            raise UsageError(f"{where} {path}: cannot be written (permission denied)")
    else:
        check_writable(path.parent, f"{where} {path}")
