"""Addresses with their secrets kept out of sight: a URI's password never reaches a message,
a log line, an MLflow tag or a report.

``mysql://user:password@host/db`` is shown as ``mysql://user:***@host/db``; the URI itself is
still used as given wherever something connects with it.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import ParseResult, urlparse

from gppo.errors import UsageError

#: ``scheme://user:password@``: the password is what follows the first ``:`` of the part
#: before the ``@`` that ends the authority. The look-behind starts a scheme only where a word
#: starts: without it every letter of a long word is tried as a scheme's first (quadratic time).
_CREDENTIALS = re.compile(
    r"(?<![A-Za-z0-9+.\-])(?P<head>[A-Za-z][A-Za-z0-9+.\-]*://[^:/@\s]*):(?P<password>[^@/\s]*)@"
)


def redact(text: str) -> str:
    """``text`` with the password of every URI in it replaced by ``***``."""
    return _CREDENTIALS.sub(lambda m: f"{m['head']}:***@", text)


def check_syntax(url: str, what: str) -> ParseResult:
    """``url`` parsed, or a one-line refusal of one that cannot be (a malformed IPv6 address, a
    port out of range), its password masked.

    Raises:
        UsageError: ``<what> <url>: not a valid URL (<cause>)``.
    """
    try:
        parsed = urlparse(url)
        parsed.port  # noqa: B018  (reading it is what checks the port)
    except ValueError as err:
        raise UsageError(f"{what} {redact(url)}: not a valid URL ({err})") from None
    return parsed


def in_memory_sqlite(parsed: ParseResult) -> bool:
    """Whether ``parsed`` (a URL with ``://``) names a sqlite database in memory
    (``sqlite://``, ``sqlite:///:memory:``, with or without a ``+driver``): one that keeps
    nothing past its process, and that each worker would see as its own, empty."""
    return parsed.scheme.partition("+")[0] == "sqlite" and parsed.path in ("", "/", "/:memory:")


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, or ``None`` for any other store (a server,
    a database server, a sqlite database in memory)."""
    parsed = urlparse(uri)
    if parsed.scheme != "sqlite" or parsed.path in ("", "/", "/:memory:"):
        return None
    return Path(parsed.path[1:])  # sqlite:///rel.db is relative, sqlite:////abs.db absolute
