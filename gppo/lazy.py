"""Package namespaces whose names are imported on first use.

A package's ``__init__`` that imported its submodules eagerly would make any import under it
(``gppo.spec.study_file``, ``gppo.algorithms.presets``) import torch, MLflow or the
statistics as well: seconds before the CLI can answer ``--help`` or name a study file's
error. The packages list where each public name lives instead, and ``lazy_exports`` fetches
it when it is first asked for (PEP 562).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package`` that imports ``homes[name]`` (a module's
    dotted name) when ``name`` is first read, and keeps the value in the package's namespace
    so that later reads cost nothing. Other names raise ``AttributeError``, as a module does,
    which also lets ``from package import submodule`` import the submodule."""

    def attribute(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home), name)
        setattr(sys.modules[package], name, value)
        return value

    return attribute
