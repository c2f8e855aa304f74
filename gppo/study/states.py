"""A study's saved training states: one per unfinished cell, in ``<output>/states/``.

Each cell's run saves its resumable training state (``gppo.algorithms.training_state``) as
``<config hash>.pt`` and, beside it, a small marker ``<config hash>.json`` that says which MLflow
run the state belongs to and how far it got: the runner reads markers to decide which runs to
reopen and the status view to show progress, without loading megabytes of state. The marker is
written after the state, so it never names a state that is not on disk. A finished cell's files
are removed.

On a cluster, the output folder must be shared by every node (a retried task resumes from the
state its first attempt saved there).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gppo.checkpoint import load_training_state, save_training_state


@dataclass(frozen=True)
class StatePolicy:
    """Where a study's runs keep their training states, and how often they save them."""

    folder: str
    every_steps: int
    every_seconds: float | None


@dataclass(frozen=True)
class StateMarker:
    """What a saved state belongs to: the cell's MLflow run, and the env steps it reached."""

    run_id: str
    name: str
    env_steps: int


def _paths(folder: str | Path, config_hash: str) -> tuple[Path, Path]:
    base = Path(folder) / config_hash
    return base.with_suffix(".pt"), base.with_suffix(".json")


def read_marker(folder: str | Path, config_hash: str) -> StateMarker | None:
    """The marker of a cell's saved state, or ``None`` when there is none (or it is unreadable:
    a state nobody can attribute is not resumed)."""
    state, marker = _paths(folder, config_hash)
    try:
        data = json.loads(marker.read_text())
        if not state.exists():
            return None
        return StateMarker(str(data["run_id"]), str(data["name"]), int(data["env_steps"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def save(folder: str | Path, config_hash: str, marker: StateMarker, state: dict[str, Any]) -> None:
    """Write a cell's state, then its marker, each atomically."""
    path, marker_path = _paths(folder, config_hash)
    save_training_state(path, state)
    fd, tmp = tempfile.mkstemp(dir=marker_path.parent, prefix=f".{marker_path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump({"run_id": marker.run_id, "name": marker.name, "env_steps": marker.env_steps}, f)
    os.replace(tmp, marker_path)


def load(folder: str | Path, config_hash: str) -> dict[str, Any]:
    """A cell's saved training state (see :func:`gppo.checkpoint.load_training_state`)."""
    return load_training_state(_paths(folder, config_hash)[0])


def remove(folder: str | Path, config_hash: str) -> None:
    """Forget a cell's state (it finished, or it must start again from zero)."""
    for path in _paths(folder, config_hash)[::-1]:  # the marker first: never a marker alone
        path.unlink(missing_ok=True)
