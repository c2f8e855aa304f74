"""CI and developer sessions. ``nox`` alone runs ``tests``; CI runs ``tests lint typecheck``.

Every install goes through ``constraints.txt`` so sessions get exactly the pinned stack.
"""

from __future__ import annotations

import nox

nox.options.sessions = ["tests"]
nox.options.default_venv_backend = "venv"

PYTHON = "3.11"
PYPROJECT = nox.project.load_toml("pyproject.toml")
CONSTRAINTS = ("-c", "constraints.txt")


def install_project(session: nox.Session, *groups: str) -> None:
    """The package with its runtime dependencies, plus the named dependency groups."""
    extra = [req for group in groups for req in nox.project.dependency_groups(PYPROJECT, group)]
    session.install(*CONSTRAINTS, "-e", ".", *extra)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The test suite (CPU, minutes). Extra arguments go to pytest."""
    install_project(session, "test")
    session.run("pytest", *session.posargs)


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff (lint and format check) over the code, hadolint over the Dockerfile."""
    session.install(*CONSTRAINTS, *nox.project.dependency_groups(PYPROJECT, "lint"))
    session.run("ruff", "check", "gppo", "tests", "benchmarks", "noxfile.py")
    session.run("ruff", "format", "--check", "gppo", "tests", "benchmarks", "noxfile.py")
    session.run("hadolint", "Dockerfile")


@nox.session(python=PYTHON)
def typecheck(session: nox.Session) -> None:
    """mypy --strict over the package."""
    install_project(session, "typecheck")
    session.run("mypy")


@nox.session(python=PYTHON)
def smoke(session: nox.Session) -> None:
    """One tiny training run end to end through the console script."""
    install_project(session)
    out = session.create_tmp()
    session.run(
        "gppo-study",
        "train",
        "--algo",
        "ppo",
        "--env",
        "InvertedPendulum-v5",
        "--steps",
        "4096",
        "--eval-episodes",
        "5",
        "--eval-perturb",
        "nominal",
        "--eval-perturb",
        "gravity=0.5",
        "--out",
        f"{out}/smoke",
    )


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Throughput and learning benchmarks (long; not part of CI). Pass a script name to pick."""
    install_project(session, "bench")
    scripts = session.posargs or ["benchmarks/throughput.py", "benchmarks/learning.py"]
    for script in scripts:
        session.run("python", script)
