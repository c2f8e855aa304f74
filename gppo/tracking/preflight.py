"""Checks a store before MLflow or Optuna opens it: a damaged or foreign sqlite file, a folder
where a new file cannot be made, a tracking server that does not answer.

Left to themselves, MLflow and Optuna answer these with tracebacks or worse: both create their
tables in any sqlite file that lacks them (so a file that is not theirs gets changed), and
MLflow's HTTP client retries a server that is down for minutes before it fails. Each check here
reads without writing (sqlite in read-only mode, one short HTTP request) and raises a one-line
:class:`~gppo.errors.UsageError` naming the file or address and the cause.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import sqlite3
import ssl
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

from gppo.errors import UsageError
from gppo.folders import check_writable
from gppo.uris import check_syntax, in_memory_sqlite, redact, sqlite_path

log = logging.getLogger(__name__)

#: Tables every MLflow tracking store has, in all its schema versions.
MLFLOW_TABLES = ("experiments", "runs")
#: Tables every Optuna RDB storage has.
OPTUNA_TABLES = ("studies", "trials")
#: Seconds the health request to a tracking server may take. A live server answers in
#: milliseconds; this bounds the wait for one that does not (packets dropped, host down).
SERVER_TIMEOUT_S = 3.0
#: Seconds to wait for a sqlite file another process holds locked for writing.
SQLITE_BUSY_S = 10.0
#: Checks already passed in this process: servers by address, sqlite files by path, size and
#: mtime (a changed file is checked again). A worker process, or a command that opens one store
#: twice, checks it once.
_ANSWERED: set[str] = set()
_PASSED: set[tuple[str, int, int]] = set()


def check_tracking_store(uri: str) -> None:
    """Check the MLflow store ``uri`` before it is opened: a sqlite file must be intact and
    MLflow's (or not exist yet, in a folder that can be made); a server must answer.

    Raises:
        UsageError: one line naming the file or address and the cause.
    """
    parsed = check_syntax(uri, "MLflow store")
    if parsed.scheme == "databricks" or uri == "databricks":
        check_databricks(uri)
        return
    if parsed.scheme in ("http", "https"):
        if uri not in _ANSWERED:
            check_server(uri)
            _ANSWERED.add(uri)
        return
    if _database(uri):
        check_database(uri, "MLflow store")
        return
    path = sqlite_path(uri)
    if path is not None:
        check_sqlite(path, "MLflow store", MLFLOW_TABLES, Path(f"{path}.lock"))


def check_databricks(uri: str) -> None:
    """Refuse a Databricks store when this machine has no Databricks credentials at all (no
    ``DATABRICKS_HOST`` and no configuration file): MLflow answers that with a traceback.
    Whether the credentials are good is Databricks' to say.

    Raises:
        UsageError: naming the store and where credentials go.
    """
    config = Path(os.environ.get("DATABRICKS_CONFIG_FILE", "~/.databrickscfg")).expanduser()
    if os.environ.get("DATABRICKS_HOST") or config.is_file():
        return
    raise UsageError(
        f"MLflow store {redact(uri)}: no Databricks credentials on this machine: set "
        f"DATABRICKS_HOST and DATABRICKS_TOKEN, or write {config} (databricks auth login)"
    )


def check_optuna_storage(url: str) -> None:
    """Check the Optuna storage ``url`` before it is opened (a sqlite file as
    :func:`check_tracking_store` does, a journal file as
    :func:`~gppo.spec.optuna_journal.check_journal`; other databases are left to Optuna).

    Raises:
        UsageError: one line naming the file and the cause.
    """
    if "://" not in url:
        from gppo.spec.optuna_journal import check_journal

        check_journal(Path(url), "Optuna journal")
        return
    if in_memory_sqlite(check_syntax(url, "Optuna storage")):
        raise UsageError(
            f"Optuna storage {redact(url)}: a sqlite database in memory keeps no trial past "
            "this process (and workers would each see their own): give a file, "
            "sqlite:///path/optuna.db, or a journal file's path"
        )
    if _database(url):
        check_database(url, "Optuna storage")
        return
    path = sqlite_path(url)
    if path is not None:
        check_sqlite(path, "Optuna storage", OPTUNA_TABLES)


#: SQLAlchemy's database servers (a URL's scheme, before any ``+driver``), which MLflow and
#: Optuna both take as stores.
DATABASE_DIALECTS = ("mysql", "mariadb", "postgresql", "postgres", "mssql", "oracle")


#: What to install for a dialect whose default driver is missing.
_DRIVER_HINTS = {
    "mysql": " (pip install pymysql, and write the URL as mysql+pymysql://...)",
    "mariadb": " (pip install pymysql, and write the URL as mariadb+pymysql://...)",
    "postgresql": " (pip install psycopg2-binary)",
    "postgres": " (pip install psycopg2-binary)",
}


def _database(url: str) -> bool:
    return urlparse(url).scheme.split("+")[0] in DATABASE_DIALECTS


def check_database(url: str, what: str, timeout: float = SERVER_TIMEOUT_S) -> None:
    """Connect once to a database server store (MySQL, PostgreSQL, ...): refuse, in one line
    that shows the URL without its password, one whose driver is not installed or that does not
    answer within ``timeout`` seconds (MLflow and Optuna answer both with tracebacks).

    Raises:
        UsageError: naming the store (password masked) and the cause.
    """
    if url in _ANSWERED:
        return
    import sqlalchemy

    label = f"{what} {redact(url)}"
    dialect = urlparse(url).scheme.split("+")[0]
    args = {"connect_timeout": int(max(timeout, 1))} if dialect != "mssql" else {}
    try:
        engine = sqlalchemy.create_engine(url, connect_args=args)
    except ImportError as err:  # the dialect's driver
        raise UsageError(
            f"{label}: its database driver is not installed ({err.name or err}); install one "
            f"for {dialect} in this environment{_DRIVER_HINTS.get(dialect, '')}"
        ) from None
    except Exception as err:  # a malformed URL
        raise UsageError(f"{label}: not a database URL SQLAlchemy can read ({err})") from None
    try:
        engine.connect().close()
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UsageError(f"{label}: cannot connect ({redact(first)})") from None
    finally:
        engine.dispose()
    _ANSWERED.add(url)


def check_server(url: str, timeout: float = SERVER_TIMEOUT_S) -> None:
    """One ``GET <url>/health`` without retries: refuse a server that cannot be reached, does
    not answer within ``timeout`` seconds, or answers with a server error (MLflow would retry
    each of these for minutes). Any other answer means a server is there; what it says to the
    real requests (authentication, say) is MLflow's to report.

    Raises:
        UsageError: naming the address and the cause.
    """
    health = f"{url.rstrip('/')}/health"
    label = f"MLflow tracking server {url}"
    try:
        with urllib.request.urlopen(health, timeout=timeout):
            return
    except urllib.error.HTTPError as err:
        if err.code >= 500:
            raise UsageError(
                f"{label}: answers GET {health} with HTTP {err.code} {err.reason}"
            ) from None
        log.debug("%s answers /health with HTTP %s; going on", url, err.code)
    except urllib.error.URLError as err:
        if isinstance(err.reason, ssl.SSLError):
            # A server is there; MLflow has its own TLS settings (custom CA, insecure TLS).
            log.debug("%s: TLS error on /health (%s); left to MLflow", url, err.reason)
            return
        raise UsageError(f"{label} does not answer: {_cause(err.reason, timeout)}") from None
    except OSError as err:  # a timeout or reset while reading the answer
        raise UsageError(f"{label} does not answer: {_cause(err, timeout)}") from None


def _cause(reason: object, timeout: float) -> str:
    if isinstance(reason, TimeoutError):
        return f"no answer within {timeout:g} s"
    if isinstance(reason, OSError) and reason.strerror:
        return reason.strerror
    return str(reason)


def check_sqlite(path: Path, kind: str, tables: tuple[str, ...], lock: Path | None = None) -> None:
    """Refuse a sqlite file that is damaged, or holds tables but not ``tables``.

    A file that does not exist is a store not created yet: its folder must be one that can be
    made. A database without any table is new too: the store creates its tables. An empty
    file (0 bytes) is refused, unchanged: it is a store truncated or a creation cut short, and
    a new store over it would hide that. The file is opened read-only (nothing in it
    changes), checked with ``PRAGMA quick_check`` (every page of the file is read, so a
    truncated or overwritten file shows), and its tables are listed.

    Two states cannot be read without writing, and are not refused: a hot rollback journal
    (a process died inside a write; the store's next writer rolls it back, as sqlite is meant
    to), and a file locked by a writer for longer than :data:`SQLITE_BUSY_S`.

    Args:
        path: the database file.
        kind: what it is, for the message (``MLflow store``).
        tables: tables any store of that kind has.
        lock: a lock file that the store's creator holds while it makes the tables; if it
            exists, the check waits for it (half-made tables are not a foreign database).

    Raises:
        UsageError: ``<kind> <path>: <cause>``, one line.
    """
    label = f"{kind} {path}"
    if not os.path.lexists(path):
        check_writable(path.parent, label)
        return
    if path.is_dir():
        raise UsageError(f"{label}: is a folder, not a sqlite file")
    try:  # sqlite says "unable to open database file" for any reason; the OS says which
        path.open("rb").close()
    except OSError as err:
        raise UsageError(f"{label}: cannot be read: {err.strerror or err}") from None
    stat = path.stat()
    if stat.st_size == 0:
        # sqlite reads an empty file as an empty database, and MLflow or Optuna would make
        # their tables in it; but an empty file where a store should be is one cut short or
        # truncated, and a new store over it would hide that.
        raise UsageError(
            f"{label}: an empty file (0 bytes), not a store: a store that was truncated, or a "
            "creation cut short? It is left as it is: move it away to start a new store there"
        )
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns)
    if key in _PASSED:
        return
    with _shared_lock(lock):
        try:
            with contextlib.closing(
                sqlite3.connect(
                    f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=SQLITE_BUSY_S
                )
            ) as conn:
                problems = [str(row[0]) for row in conn.execute("PRAGMA quick_check(1)")]
                found = {
                    str(row[0])
                    for row in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
                }
        except sqlite3.Error as err:
            code = getattr(err, "sqlite_errorname", "")
            if code == "SQLITE_READONLY_ROLLBACK" or code.startswith(
                ("SQLITE_BUSY", "SQLITE_LOCKED")
            ):
                log.info("%s: not checked (%s); the store opens it as usual", label, code)
                return
            raise UsageError(
                f"{label}: damaged or not a sqlite file: {err} ({code or 'sqlite error'})"
            ) from None
    if problems != ["ok"]:
        raise UsageError(f"{label}: the sqlite file is damaged: {problems[0]} (PRAGMA quick_check)")
    migrating = sorted(name for name in found if name.startswith("_alembic_tmp_"))
    if migrating:
        # Alembic's batch migrations copy a table to _alembic_tmp_<name> and rename it back;
        # one left behind fails every later migration ("already exists").
        raise UsageError(
            f"{label}: a schema migration was cut short in it (table {migrating[0]} is left "
            "over), so the store cannot be opened: restore it from a copy, or move it away"
        )
    # As MLflow counts: a file with no tables but sqlite's own and alembic's is a new store.
    held = sorted(name for name in found if not name.startswith(("sqlite_", "alembic_")))
    missing = [name for name in tables if name not in found]
    if held and missing:
        shown = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
        raise UsageError(
            f"{label}: not an {kind}: the sqlite file holds the tables {shown} but not "
            f"{', '.join(missing)}"
        )
    _PASSED.add(key)


@contextlib.contextmanager
def _shared_lock(lock: Path | None) -> Iterator[None]:
    """Hold ``lock`` shared while the block runs, if the file exists (never creates it)."""
    if lock is None:
        yield
        return
    try:
        handle = lock.open("r")
    except OSError:  # absent (no store creator ever ran here) or unreadable: nothing to wait for
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
