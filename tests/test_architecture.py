"""The layering of the package, checked on its source with ``ast``.

Data flows one way (docs/design.md): the engine (envs, models, algorithms, agent, evaluation,
checkpoint, the run core) knows nothing of studies, analysis, MLflow, Optuna, Ray or the CLI;
and only ``cli.py`` prints, everything else logs.

Inside the study package, imports only go *down*: a subpackage of ``gppo/study`` (``tuning``)
builds on the modules beside it, so a module of ``gppo/study`` itself may not import from any of
its subpackages. An *upward* import is one from a module to a package nested below its own, here
any import of ``gppo.study.<subpackage>`` (or of something in it) by a module directly in
``gppo/study/``; the subpackage's own modules may import each other and everything in
``gppo/study/``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import gppo

PACKAGE = Path(gppo.__file__).resolve().parent
ENGINE_DIRS = ("envs", "models", "algorithms")
ENGINE_FILES = (
    "agent.py",
    "choices.py",
    "arithmetic.py",
    "evaluation.py",
    "checkpoint.py",
    "errors.py",
    "run_core.py",
    "run_folder.py",
    "__init__.py",
)
FORBIDDEN = ("mlflow", "optuna", "ray", "gppo.study", "gppo.analysis", "gppo.cli")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module a source file imports, relative imports resolved against ``module``.

    ``from a import b`` yields both ``a`` and ``a.b`` (``b`` may be a submodule).
    """
    package = module if is_package else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def is_forbidden(name: str) -> bool:
    """Whether ``name`` is one of :data:`FORBIDDEN` or inside one."""
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def print_calls(source: str) -> list[int]:
    """Line numbers of calls to the builtin ``print``."""
    return [
        node.lineno
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "print"
    ]


def _engine_files() -> list[Path]:
    files = [PACKAGE / name for name in ENGINE_FILES if (PACKAGE / name).exists()]
    for directory in ENGINE_DIRS:
        files += sorted((PACKAGE / directory).rglob("*.py"))
    return files


ENGINE = _engine_files()
NOT_CLI = sorted(p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "cli.py")
ANALYSIS = sorted((PACKAGE / "analysis").rglob("*.py"))
#: Analysis reads only the tidy frames that gppo.study.results fills (docs/design.md): never MLflow,
#: the study runner, the CLI or the engine's training code.
ANALYSIS_FORBIDDEN = (
    *FORBIDDEN,
    "torch",
    "gpytorch",
    "gppo.algorithms",
    "gppo.models",
    "gppo.envs",
    "gppo.agent",
    "gppo.evaluation",
    "gppo.checkpoint",
)


STUDY = PACKAGE / "study"
#: The modules directly in gppo/study (not in a subpackage of it).
STUDY_TOP = sorted(STUDY.glob("*.py"))
#: The subpackages of gppo/study, as dotted module names (``gppo.study.tuning``).
STUDY_SUBPACKAGES = tuple(
    f"gppo.study.{p.name}" for p in sorted(STUDY.iterdir()) if (p / "__init__.py").exists()
)


def upward_imports(names: set[str]) -> list[str]:
    """The names that a module directly in ``gppo/study`` may not import: those in one of its
    subpackages (see the module docstring)."""
    return sorted(
        n for n in names if any(n == s or n.startswith(s + ".") for s in STUDY_SUBPACKAGES)
    )


def test_the_checks_see_the_engine() -> None:
    """The file lists are not empty by accident (a moved package would make the tests vacuous)."""
    names = {p.relative_to(PACKAGE).as_posix() for p in ENGINE}
    assert {
        "algorithms/ppo.py",
        "envs/make.py",
        "models/mlp.py",
        "checkpoint.py",
        "run_core.py",
    } <= names
    assert PACKAGE / "envs" / "make.py" in NOT_CLI
    assert PACKAGE / "analysis" / "stats.py" in ANALYSIS
    assert (PACKAGE / "cli.py").exists()
    assert STUDY / "spec.py" in STUDY_TOP
    assert STUDY / "tuning" / "trial.py" not in STUDY_TOP
    assert "gppo.study.tuning" in STUDY_SUBPACKAGES


@pytest.mark.parametrize(
    ("source", "module", "expected"),
    [
        ("import mlflow.tracking", "gppo.envs.make", True),
        ("from optuna import Trial", "gppo.envs.make", True),
        ("import ray", "gppo.agent", True),
        ("from gppo import cli", "gppo.agent", True),
        ("from gppo.study.runner import run", "gppo.agent", True),
        ("from ..analysis import stats", "gppo.algorithms.ppo", True),
        ("from .. import cli", "gppo.algorithms.ppo", True),
        ("from . import study", "gppo", True),
        ("import rayon", "gppo.agent", False),
        ("from gppo.envs import make_env", "gppo.agent", False),
        ("from .returns import gae", "gppo.algorithms.ppo", False),
    ],
)
def test_import_checker(source: str, module: str, expected: bool) -> None:
    """The checker itself: it catches direct, from- and relative imports, and nothing else."""
    names = imported_modules(source, module, is_package=module == "gppo")
    assert any(is_forbidden(n) for n in names) is expected


@pytest.mark.parametrize(
    ("source", "module", "expected"),
    [
        ("from gppo.study.tuning.spec import TuningSpec", "gppo.study.spec", True),
        ("from gppo.study.tuning import trial", "gppo.study.progress", True),
        ("import gppo.study.tuning.search", "gppo.study.runner", True),
        ("from .tuning.job import TuningJob", "gppo.study.runner", True),
        ("from . import tuning", "gppo.study.runner", True),
        ("from gppo.study.tuning_spec import TuningSpec", "gppo.study.spec", False),
        ("from gppo.study.tracking import Store", "gppo.study.runner", False),
        ("from .plan import Plan", "gppo.study.runner", False),
    ],
)
def test_upward_import_checker(source: str, module: str, expected: bool) -> None:
    """The checker itself: an import of a study subpackage from beside it is caught, by any
    spelling (the spec importing the tuning section from ``tuning/spec.py`` was one)."""
    assert bool(upward_imports(imported_modules(source, module))) is expected


def test_print_checker() -> None:
    """The checker itself: a bare print call is found; a method named print is not."""
    assert print_calls("x = 1\nprint(x)\n") == [2]
    assert print_calls("console.print('x')\n") == []


@pytest.mark.parametrize("path", ENGINE, ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_engine_imports_nothing_upstream(path: Path) -> None:
    """No engine module imports MLflow, Optuna, Ray, the study runner, analysis or the CLI."""
    names = imported_modules(path.read_text(), _module_name(path), path.name == "__init__.py")
    bad = sorted(n for n in names if is_forbidden(n))
    assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"


@pytest.mark.parametrize("path", ANALYSIS, ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_analysis_reads_only_the_frames(path: Path) -> None:
    """Analysis imports neither MLflow, the runner, the CLI nor the engine's training code."""
    names = imported_modules(path.read_text(), _module_name(path), path.name == "__init__.py")
    own = {n for n in names if n == "gppo.analysis" or n.startswith("gppo.analysis.")}
    bad = sorted(
        n for n in names - own if any(n == f or n.startswith(f + ".") for f in ANALYSIS_FORBIDDEN)
    )
    assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"


@pytest.mark.parametrize("path", STUDY_TOP, ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_the_study_package_imports_nothing_upward(path: Path) -> None:
    """A module of ``gppo/study`` imports nothing from a subpackage of it (``gppo/study/tuning``),
    not even for type checking: the subpackages build on it, not it on them."""
    names = imported_modules(path.read_text(), _module_name(path), path.name == "__init__.py")
    bad = upward_imports(names)
    assert not bad, f"{path.relative_to(PACKAGE)} imports {bad} (upward)"


@pytest.mark.parametrize("path", NOT_CLI, ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_only_cli_prints(path: Path) -> None:
    """Library code logs; only ``cli.py`` calls ``print``."""
    lines = print_calls(path.read_text())
    assert not lines, f"{path.relative_to(PACKAGE)} calls print() on lines {lines}"
