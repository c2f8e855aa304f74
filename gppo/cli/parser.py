"""The command line's grammar: every command, option and value type of ``gppo-study``."""

from __future__ import annotations

import argparse
import os
import sys
from importlib import metadata
from typing import NoReturn

from gppo import arithmetic
from gppo.algorithms.catalogue import CONFIGS
from gppo.cli.console import err
from gppo.cli.study_commands import cmd_plan, cmd_report, cmd_run, cmd_status, cmd_tune
from gppo.cli.train_command import cmd_train
from gppo.seeds import MAX_SEED

#: What ``gppo-study --help`` says the program is.
DESCRIPTION = (
    "``gppo-study``: the command line. It parses, calls the library, and prints; nothing else."
)


def _whole_number(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        rule = "positive" if minimum == 1 else f"{minimum} or more"
        raise argparse.ArgumentTypeError(f"must be {rule}, got {value}")
    return value


def _non_negative_int(text: str) -> int:
    return _whole_number(text, 0)


def _positive_int(text: str) -> int:
    return _whole_number(text, 1)


def _path(text: str) -> str:
    """A path as a shell would read it: ``~`` and ``~user`` expanded (a quoted ``~`` reaches
    the program as it is, and would otherwise become a folder named ``~``)."""
    return os.path.expanduser(text)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, 2**32), got {value}")
    return value


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``gppo-study: error: ...``) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        err.print(f"gppo-study: error: {message} (see {self.prog} --help)")
        sys.exit(2)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def _version() -> str:
    try:
        return metadata.version("gppo-study")
    except metadata.PackageNotFoundError:  # imported from a source tree that was never installed
        return "unknown (not installed)"


#: Seconds between status lines when stdout is not a terminal (``--status-interval``).
STATUS_INTERVAL_S = 60.0


def _add_status_interval(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--status-interval",
        type=_seconds,
        default=STATUS_INTERVAL_S,
        metavar="SECONDS",
        help="seconds between status lines (finished, running, failed, remaining, ETA) when "
        f"stdout is not a terminal (default {STATUS_INTERVAL_S:.0f})",
    )


def _add_arithmetic(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arithmetic",
        choices=arithmetic.MODES,
        default="native",
        help="native: this CPU's fastest kernels, the same digits on the same CPU kind; "
        "portable: kernels every x86-64 CPU with AVX2 and FMA runs alike, one thread "
        "(default native; gppo.arithmetic)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="gppo-study", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"gppo-study {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    p = sub.add_parser("train", help="train one run and evaluate it")
    p.add_argument("--algo", help=f"one of {', '.join(sorted(CONFIGS))}")
    p.add_argument("--env", help="Gymnasium id, e.g. Walker2d-v5")
    p.add_argument("--seed", type=_seed, default=0)
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=_positive_int, help="budget in env steps")
    budget.add_argument("--episodes", type=_positive_int, help="budget in training episodes")
    p.add_argument("--perturb", default="nominal", help="training dynamics, e.g. gravity=0.5")
    p.add_argument(
        "--eval-perturb",
        action="append",
        help="evaluate on this variant too (repeatable; default: the training one)",
    )
    p.add_argument("--eval-episodes", type=_positive_int, default=100)
    p.add_argument("--stochastic", action="store_true", help="evaluate with sampled actions")
    p.add_argument("--num-envs", type=_positive_int, help="parallel envs (default per algorithm)")
    p.add_argument(
        "--preset",
        help="named hyperparameters per env, under --set: 'authors' runs gppo and ppo as the "
        "GPPO paper's code did",
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="hyperparameter override")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
    _add_arithmetic(p)
    p.add_argument(
        "--out", type=_path, help="output folder (default runs/<algo>-<env>-<perturb>-seed<seed>)"
    )
    p.add_argument(
        "--checkpoint-every",
        type=_non_negative_int,
        default=50_000,
        metavar="N",
        help="save the resumable training state to OUT/state.pt every N env steps (and every "
        "5 minutes); 0: never (default 50000)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the earlier run whose results or saved state are in --out (without it, "
        "such a folder is refused)",
    )
    p.add_argument(
        "--resume",
        type=_path,
        metavar="DIR",
        help="continue the killed run whose --out folder is DIR, with its own options",
    )
    p.set_defaults(func=cmd_train)
    for name, func, what in (
        ("run", cmd_run, "run every unfinished run of a study"),
        ("plan", cmd_plan, "print a study's expanded grid"),
        ("status", cmd_status, "show a study's state from MLflow"),
    ):
        sp = sub.add_parser(name, help=what)
        sp.add_argument("study", type=_path, help="the study file (study.yaml)")
        if name == "run":
            sp.add_argument("--workers", type=_positive_int, help="override executor workers")
            _add_status_interval(sp)
        if name == "plan":
            sp.add_argument(
                "--estimate",
                action="store_true",
                help="also estimate CPU-hours and wall time from a short calibration run of "
                "each algorithm on each environment (seconds each, on this machine)",
            )
            sp.add_argument(
                "--workers", type=_positive_int, help="workers to schedule the estimate on"
            )
        sp.set_defaults(func=func)
    sp = sub.add_parser("tune", help="tune hyperparameters with Optuna (the tuning section)")
    sp.add_argument("study", type=_path, help="the study file (study.yaml) with a tuning section")
    sp.add_argument("--workers", type=_positive_int, default=1, help="trials run in parallel")
    sp.add_argument(
        "--storage",
        help="Optuna storage: a database URL or a journal file's path (default "
        "<output>/optuna.db, or <output>/optuna.journal for more than 2 workers)",
    )
    sp.add_argument(
        "--export", type=_path, metavar="PATH", help="write the best parameters to this file"
    )
    sp.add_argument("--force", action="store_true", help="let --export replace a file that exists")
    _add_status_interval(sp)
    sp.set_defaults(func=cmd_tune)
    sp = sub.add_parser("report", help="write a study's report: IQM tables, figures, report.html")
    sp.add_argument("study", type=_path, help="the study file (study.yaml)")
    sp.add_argument("--out", type=_path, help="report folder (default <output>/report)")
    reps = sp.add_mutually_exclusive_group()
    reps.add_argument("--reps", type=_positive_int, help="bootstrap resamples (default 50,000)")
    reps.add_argument("--quick", action="store_true", help="2,000 bootstrap resamples")
    sp.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default 0)")
    sp.add_argument(
        "--compare",
        default="auto",
        help="published values beside ours: paper, none, or auto (paper if it has the cells)",
    )
    sp.add_argument(
        "--store",
        type=_path,
        help="read this MLflow store instead (a copied study folder, its mlflow.db, or a URI)",
    )
    sp.set_defaults(func=cmd_report)
    return parser
