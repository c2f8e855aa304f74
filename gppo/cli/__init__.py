"""``gppo-study``: the command line. It parses, calls the library, and prints; nothing else.

Only what parsing and one-line errors need is imported up front: torch, MLflow and the
statistics take seconds to import, and ``--help``, ``--version`` and a bad argument or study
file answer without them. Each command imports what it uses. Modules: :mod:`~gppo.cli.parser`
(the grammar), :mod:`~gppo.cli.train_command`, :mod:`~gppo.cli.study_commands`,
:mod:`~gppo.cli.progress_lines` (what they print while they work), :mod:`~gppo.cli.console`.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Sequence

from gppo.cli.console import err
from gppo.cli.parser import build_parser
from gppo.errors import NumericalError, Terminated, UsageError, raise_terminated
from gppo.uris import redact

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gppo-study`` console script; returns the exit code."""
    # MLflow's INFO lines are database set-up chatter; its loggers are configured at import
    # (in worker processes too), which reads this variable.
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:  # usage errors and --help: return the code, do not raise
        return int(exit_.code or 0)
    # A command whose arithmetic differs from this process's restarts itself with the mode's
    # environment (gppo.arithmetic.enter); only as the console script, never inside a caller.
    args.may_restart = argv is None
    if argv is None:
        # SIGTERM unwinds as Ctrl-C does (gppo.errors.Terminated); only as the console script,
        # never in a caller's process, whose signals are its own.
        signal.signal(signal.SIGTERM, raise_terminated)
    try:
        return int(args.func(args))
    except UsageError as error:
        err.print(f"gppo-study: error: {redact(str(error))}")
        return 2
    except NumericalError as error:
        err.print(f"gppo-study: training failed: {redact(str(error))}")
        return 1
    except KeyboardInterrupt as interrupt:
        # A second Ctrl-C (or SIGTERM) while the interpreter shuts down would turn the exit into
        # a death by signal instead of code 130 (143): the first one has been heard.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if isinstance(interrupt, Terminated):
            err.print("gppo-study: terminated (SIGTERM)")
            return 143
        err.print("gppo-study: interrupted")
        return 130
