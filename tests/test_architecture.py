"""The layering of the package, checked on its source with ``ast``.

Data flows one way (docs/design.md). Every module of ``gppo`` belongs to one layer, and a
module imports only from its own layer or those below it, bottom to top:

    base < envs < models < algorithms < run core < analysis < spec < tracking < study < tuning < cli

(base: errors, lazy imports, the ``Literal`` choices, folders, URIs, seeds, arithmetic; models
includes the agent that acts with them; run core: training, evaluating and checkpointing one
run). An *upward* import is one from a module to a layer above its own; it is refused even for
type checking and even inside a function, since the layer below must make sense without the
one above. Third-party doors have one owner each: only ``gppo.tracking`` imports MLflow, only
``gppo.tuning`` Optuna, only ``gppo.study`` Ray; the analysis imports no torch. The module-level
imports have no cycle, and only the CLI prints.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import gppo

PACKAGE = Path(gppo.__file__).resolve().parent

#: The layers, bottom to top: each a name and the modules (or packages, with everything in
#: them) that make it up.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "base",
        (
            "gppo",
            "gppo.errors",
            "gppo.lazy",
            "gppo.choices",
            "gppo.folders",
            "gppo.uris",
            "gppo.seeds",
            "gppo.arithmetic",
        ),
    ),
    ("envs", ("gppo.envs",)),
    ("models", ("gppo.models", "gppo.agent")),
    ("algorithms", ("gppo.algorithms",)),
    ("run core", ("gppo.evaluation", "gppo.checkpoint", "gppo.run_core", "gppo.run_folder")),
    ("analysis", ("gppo.analysis",)),
    ("spec", ("gppo.spec",)),
    ("tracking", ("gppo.tracking",)),
    ("study", ("gppo.study",)),
    ("tuning", ("gppo.tuning",)),
    ("cli", ("gppo.cli",)),
)
LAYER_NAMES = [name for name, _ in LAYERS]
#: Third-party packages and the one layer that may import each.
OWNERS = {"mlflow": "tracking", "optuna": "tuning", "ray": "study"}
#: What analysis never imports: it reads only the tidy frames that gppo.tracking.results fills.
ANALYSIS_NEVER = ("torch", "gpytorch")


def module_name(path: Path) -> str:
    """The dotted name of a source file of the package."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> str | None:
    """The layer of a ``gppo`` module (the longest listed prefix decides); ``None`` if none."""
    matches = [
        (len(member), name)
        for name, members in LAYERS
        for member in members
        if module == member or module.startswith(member + ".")
    ]
    return max(matches)[1] if matches else None


def imported_modules(
    source: str, module: str, is_package: bool = False, top_level_only: bool = False
) -> set[str]:
    """Every module a source file imports, relative imports resolved against ``module``.

    ``from a import b`` yields both ``a`` and ``a.b`` (``b`` may be a submodule). With
    ``top_level_only``, only the imports that run when the module is imported: not those in
    functions, nor those under ``if TYPE_CHECKING``.
    """
    package = module if is_package else module.rpartition(".")[0]
    tree = ast.parse(source)
    nodes = list(_top_level(tree.body)) if top_level_only else list(ast.walk(tree))
    names: set[str] = set()
    for node in nodes:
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


def _top_level(body: list[ast.stmt]) -> list[ast.stmt]:
    out: list[ast.stmt] = []
    for node in body:
        if isinstance(node, ast.If):
            test = ast.unparse(node.test)
            if test not in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
                out += _top_level(node.body) + _top_level(node.orelse)
        elif isinstance(node, ast.Try):
            out += _top_level(node.body) + _top_level(node.orelse) + _top_level(node.finalbody)
            for handler in node.handlers:
                out += _top_level(handler.body)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append(node)
    return out


def upward(module: str, names: set[str]) -> list[str]:
    """The ``gppo`` modules among ``names`` that lie in a layer above ``module``'s."""
    own = LAYER_NAMES.index(layer_of(module) or "cli")
    return sorted(
        n
        for n in names
        if n in MODULES and (layer := layer_of(n)) is not None and LAYER_NAMES.index(layer) > own
    )


def foreign_doors(module: str, names: set[str]) -> list[str]:
    """The third-party imports among ``names`` that ``module``'s layer may not make."""
    layer = layer_of(module)
    bad = [
        n
        for n in names
        for package, owner in OWNERS.items()
        if (n == package or n.startswith(package + ".")) and layer != owner
    ]
    if layer == "analysis":
        bad += [n for n in names if n.split(".")[0] in ANALYSIS_NEVER]
    return sorted(bad)


def module_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def print_calls(source: str) -> list[int]:
    """Line numbers of calls to the builtin ``print``."""
    return [
        node.lineno
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "print"
    ]


def _imports(path: Path, top_level_only: bool = False) -> set[str]:
    name = module_name(path)
    return imported_modules(path.read_text(), name, path.name == "__init__.py", top_level_only)


def test_every_module_has_a_layer() -> None:
    """A new top-level module or package must be placed in a layer, not slip past the checks."""
    assert not [m for m in MODULES if layer_of(m) is None]
    assert layer_of("gppo.tracking.store") == "tracking"
    assert layer_of("gppo.agent") == "models"
    assert layer_of("gppo") == "base"
    assert {"gppo.spec.plan", "gppo.study.runner", "gppo.tuning.trial", "gppo.cli"} <= set(MODULES)


@pytest.mark.parametrize(
    ("source", "module", "expected"),
    [
        ("from gppo.study.runner import run_study", "gppo.spec.plan", ["gppo.study.runner"]),
        (
            "from ..tracking import store",
            "gppo.spec.plan",
            ["gppo.tracking", "gppo.tracking.store"],
        ),
        ("import gppo.tuning.search", "gppo.study.runner", ["gppo.tuning.search"]),
        ("from gppo import cli", "gppo.algorithms.ppo", ["gppo.cli"]),
        ("from gppo.run_core import train_run", "gppo.envs.make", ["gppo.run_core"]),
        ("from gppo.models.mlp import MLP", "gppo.envs.make", ["gppo.models.mlp"]),
        ("from gppo.spec.plan import Plan", "gppo.tracking.store", []),
        ("from .returns import gae", "gppo.algorithms.ppo", []),
        ("from gppo.errors import UsageError", "gppo.errors", []),
    ],
)
def test_upward_import_checker(source: str, module: str, expected: list[str]) -> None:
    """The checker itself: an import of a higher layer is caught by any spelling (absolute,
    relative, a package or a module in it), and an import of the same or a lower one is not."""
    assert upward(module, imported_modules(source, module)) == expected


@pytest.mark.parametrize(
    ("source", "module", "bad"),
    [
        ("import mlflow.tracking", "gppo.study.cell", True),
        ("from mlflow.entities import Run", "gppo.tracking.store", False),
        ("from optuna import Trial", "gppo.cli", True),
        ("import optuna", "gppo.tuning.search", False),
        ("import ray", "gppo.agent", True),
        ("import rayon", "gppo.agent", False),
        ("import torch", "gppo.analysis.stats", True),
    ],
)
def test_door_checker(source: str, module: str, bad: bool) -> None:
    """The checker itself: MLflow, Optuna and Ray are refused outside their owning layer."""
    assert bool(foreign_doors(module, imported_modules(source, module))) is bad


def test_cycle_checker() -> None:
    """The checker itself: a cycle of three is found, a chain is not."""
    assert module_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert module_cycles({"a": {"b"}, "b": {"c"}}) == []


def test_print_checker() -> None:
    """The checker itself: a bare print call is found; a method named print is not."""
    assert print_calls("x = 1\nprint(x)\n") == [2]
    assert print_calls("console.print('x')\n") == []


@pytest.mark.parametrize("path", MODULES.values(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_no_module_imports_a_layer_above_its_own(path: Path) -> None:
    """No import, anywhere in a module (type checking and functions included), reaches up."""
    bad = upward(module_name(path), _imports(path))
    assert not bad, f"{path.relative_to(PACKAGE)} ({layer_of(module_name(path))}) imports {bad}"


@pytest.mark.parametrize("path", MODULES.values(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_third_party_doors_have_one_owner(path: Path) -> None:
    """Only tracking imports MLflow, only tuning Optuna, only study Ray; analysis no torch."""
    bad = foreign_doors(module_name(path), _imports(path))
    assert not bad, f"{path.relative_to(PACKAGE)} imports {bad}"


def test_module_level_imports_have_no_cycle() -> None:
    """Importing any module never needs a module that needs it back."""
    graph = {
        name: {n for n in _imports(path, top_level_only=True) if n in MODULES and n != name}
        for name, path in MODULES.items()
    }
    assert module_cycles(graph) == []


def test_worker_preload_names_real_modules_of_its_layer() -> None:
    """The modules the study's fork server imports up front, named as strings, exist, and none
    of the project's lies above the layer that names them (tuning adds its own)."""
    import importlib.util

    from gppo.study.workers import WORKER_MODULES
    from gppo.tuning.runner import TUNING_WORKER_MODULES

    for owner, names in (
        ("gppo.study.workers", WORKER_MODULES),
        ("gppo.tuning.runner", TUNING_WORKER_MODULES),
    ):
        for name in names:
            assert importlib.util.find_spec(name) is not None, name
        assert upward(owner, set(names)) == [], owner
    assert set(WORKER_MODULES) < set(TUNING_WORKER_MODULES)


@pytest.mark.parametrize(
    "path",
    [p for p in MODULES.values() if layer_of(module_name(p)) != "cli"],
    ids=lambda p: p.relative_to(PACKAGE).as_posix(),
)
def test_only_cli_prints(path: Path) -> None:
    """Library code logs; only the CLI calls ``print``."""
    lines = print_calls(path.read_text())
    assert not lines, f"{path.relative_to(PACKAGE)} calls print() on lines {lines}"
