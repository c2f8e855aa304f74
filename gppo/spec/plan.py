"""A study expanded into its runs: the grid, each run's readable name and content hash.

The grid is seeds x algorithms x environments x training perturbations, in that nesting order
(seed outermost), so that the first runs done cover every cell once before the next seed starts.
A run's ``config_hash`` covers everything that determines its result and nothing else: the same
study on another machine gives the same hashes, a changed hyperparameter, budget, seed,
perturbation or evaluation setting changes them, and the study's name, output folder, tracking
URI and executor do not (the runner skips runs already FINISHED with the same hash).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from rich.table import Table
from rich.text import Text

from gppo.algorithms.budget import Budget
from gppo.algorithms.catalogue import hashed_config
from gppo.algorithms.registry import get_algorithm
from gppo.arithmetic import Mode
from gppo.choices import ActionMode
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.run_core import EvaluationPlan, RunPlan
from gppo.spec.evaluation import EvaluationSpec
from gppo.spec.study_spec import StudySpec

#: Part of every hash: bump it when the meaning of a run's identity changes, so that old
#: results are not taken for new ones.
HASH_VERSION = 1
#: Hex digits of the sha256 kept as a run's hash (64 bits: no collision within any study).
HASH_CHARS = 16
#: Rich styles of the statuses ``plan_table`` shows (MLflow's, plus ``new``), by lower case.
STATUS_STYLES: dict[str, str] = {
    "new": "dim",
    "finished": "green",
    "running": "yellow",
    "scheduled": "cyan",
    "failed": "red",
    "killed": "magenta",
}


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid, fully resolved: what the executor runs and the tracker records.

    Attributes:
        algorithm: registry name (``gppo``).
        config: the algorithm's frozen config dataclass, resolved once here from the study
            (defaults, preset, the entry's overrides, this env's overrides); every later stage
            (the run core, the tracker, the estimate) takes it as it is.
        env_id: Gymnasium id.
        num_envs: parallel training envs (the env's setting or the algorithm's default).
        perturbation: training dynamics, canonical string (``gravity=0.5``).
        eval_perturbations: dynamics of the evaluations, canonical strings, in the study's order.
        evaluation: episodes, periodic evaluation and action mode.
        seed: the one seed of the run.
        budget_amount: training budget, in ``budget_unit`` (see :attr:`budget`).
        budget_unit: ``steps`` (summed over the parallel envs) or ``episodes``.
        eval_grid: the evaluation grid's points (canonical perturbation strings, in the grid's
            order) when the study has a grid that covers this env; else empty.
        grid_episodes: evaluation episodes at each grid point.
        arithmetic: the kernels the run computes with (:mod:`gppo.arithmetic`); not hashed: a
            study keeps one mode for all its runs (the runner checks), so the mode never tells
            two cells apart.
        label: the study's name for the algorithm entry (:attr:`AlgorithmSpec.label`); empty
            for an entry without one, which the study calls by ``algorithm``.
    """

    algorithm: str
    config: Any = field(hash=False)
    env_id: str
    num_envs: int
    perturbation: str
    eval_perturbations: tuple[str, ...]
    evaluation: EvaluationSpec
    seed: int
    budget_amount: int
    budget_unit: Literal["steps", "episodes"]
    eval_grid: tuple[str, ...] = ()
    grid_episodes: int = 0
    arithmetic: Mode = "native"
    label: str = ""

    @property
    def shown(self) -> str:
        """The algorithm as the study names it: the entry's label, or the algorithm's name."""
        return self.label or self.algorithm

    @property
    def final_prefixes(self) -> tuple[tuple[ActionMode, str], ...]:
        """``(mode, metric prefix)`` of each final evaluation: ``final`` for the headline mode
        (so a study of one mode records what it always did), ``final_<mode>`` for the others;
        their per-episode tables are ``evaluation.csv`` and ``evaluation_<mode>.csv``."""
        modes = self.evaluation.action_modes
        return ((modes[0], "final"), *((m, f"final_{m}") for m in modes[1:]))

    @property
    def budget(self) -> Budget:
        """The training budget as the engine takes it."""
        return Budget(self.budget_amount, self.budget_unit)

    @property
    def name(self) -> str:
        """Readable, unique within a study: ``gppo/Walker2d-v5/gravity=0.5/seed=2`` (the
        entry's label in place of the algorithm where it has one)."""
        return f"{self.shown}/{self.env_id}/{self.perturbation}/seed={self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """Everything that determines the run's result, as JSON-able data (what is hashed).

        A run without an evaluation grid has no ``grid`` entry at all, so studies without one
        keep the hashes (and the finished runs) they had before grids existed; likewise a run
        of an unlabelled entry has no ``label``."""
        evaluation: dict[str, Any] = {
            **self.evaluation.hashed(),
            "perturbations": list(self.eval_perturbations),
        }
        if self.eval_grid:
            evaluation["grid"] = {"points": list(self.eval_grid), "episodes": self.grid_episodes}
        labelled = {"label": self.label} if self.label else {}
        return {
            "hash_version": HASH_VERSION,
            "algorithm": self.algorithm,
            **labelled,
            "config": hashed_config(self.algorithm, self.config_fields()),
            "env": {
                "id": self.env_id,
                "num_envs": self.num_envs,
                "perturbation": self.perturbation,
            },
            "evaluation": evaluation,
            "seed": self.seed,
            "budget": {"amount": self.budget_amount, "unit": self.budget_unit},
        }

    def config_fields(self) -> dict[str, Any]:
        """The config's fields by name (``dataclasses.asdict``: tuples stay tuples), as the run's
        hash, its MLflow params and its ``config.json`` hold them."""
        return dataclasses.asdict(self.config)

    @property
    def config_hash(self) -> str:
        """First :data:`HASH_CHARS` hex digits of the sha256 of :meth:`to_dict` as canonical
        JSON (see :func:`canonical_json`)."""
        digest = hashlib.sha256(canonical_json(self.to_dict()).encode("utf-8"))
        return digest.hexdigest()[:HASH_CHARS]

    def env_spec(self, perturbation: str | None = None) -> EnvSpec:
        """The engine's env spec for training (default) or under another ``perturbation``."""
        text = self.perturbation if perturbation is None else perturbation
        return EnvSpec(self.env_id, parse_perturbation(text), self.num_envs)

    def run_plan(self) -> RunPlan:
        """The cell as the run core takes it (:class:`gppo.run_core.RunPlan`)."""
        evaluation = self.evaluation
        return RunPlan(
            self.algorithm,
            self.env_spec(),
            self.seed,
            self.budget,
            EvaluationPlan(
                tuple(parse_perturbation(text) for text in self.eval_perturbations),
                evaluation.episodes,
                evaluation.action_modes,
                evaluation.every,
                evaluation.periodic_episodes,
                tuple(parse_perturbation(text) for text in self.eval_grid),
                self.grid_episodes,
            ),
            self.config,
            arithmetic=self.arithmetic,
        )


def canonical_json(value: Any) -> str:
    """One JSON text per value: sorted keys, no spaces, tuples as lists, floats by ``repr``
    (shortest round-trip, the same on every platform); refuses anything else but JSON types.

    Raises:
        TypeError: a value that is not None, bool, int, float, str, a list, tuple or mapping
            with string keys.
    """
    return json.dumps(_plain(value), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def _plain(value: Any) -> Any:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    if isinstance(value, Mapping) and all(isinstance(key, str) for key in value):
        return {key: _plain(item) for key, item in value.items()}
    raise TypeError(f"cannot hash a {type(value).__name__}: {value!r}")


@dataclass(frozen=True)
class Plan:
    """A study's runs in their stable order.

    Attributes:
        name: the study's name.
        runs: one per grid cell, seed outermost (see the module docstring).
    """

    name: str
    runs: tuple[RunSpec, ...]

    def __post_init__(self) -> None:
        for what, keys in (("name", [r.name for r in self.runs]), ("hash", self.hashes)):
            if len(set(keys)) != len(keys):
                raise ValueError(f"plan {self.name!r}: two runs share a {what}")

    @property
    def hashes(self) -> list[str]:
        """Each run's config hash, in run order."""
        return [run.config_hash for run in self.runs]


def expand(spec: StudySpec) -> Plan:
    """The study's grid: seeds x algorithms x environments x training perturbations."""
    cells: list[tuple[str, str, Any, str, int]] = []
    for algorithm in spec.algorithms:
        default_num_envs = get_algorithm(algorithm.name).default_num_envs
        for env in spec.environments:
            config = algorithm.config(env.id)
            num_envs = env.num_envs or default_num_envs
            cells.append((algorithm.name, algorithm.label or "", config, env.id, num_envs))
    budgets = {env.id: env.budget for env in spec.environments}  # validated by Budget itself
    grid = spec.evaluate_grid
    points = tuple(text for text, _ in grid.points()) if grid is not None else ()
    # Per env: its grid points and episodes per point, or none when no grid covers it.
    grids = {
        env.id: (points, grid.episodes) if grid is not None and grid.covers(env.id) else ((), 0)
        for env in spec.environments
    }
    runs = tuple(
        RunSpec(
            algorithm=name,
            config=config,
            env_id=env_id,
            num_envs=num_envs,
            perturbation=perturbation,
            eval_perturbations=spec.perturbations.evaluate,
            evaluation=spec.evaluation,
            seed=seed,
            budget_amount=budgets[env_id].amount,
            budget_unit=budgets[env_id].unit,
            eval_grid=grids[env_id][0],
            grid_episodes=grids[env_id][1],
            arithmetic=spec.arithmetic,
            label=label,
        )
        for seed in spec.seeds
        for name, label, config, env_id, num_envs in cells
        for perturbation in spec.perturbations.train
    )
    return Plan(spec.name, runs)


def plan_table(
    plan: Plan,
    statuses: Mapping[str, str] | None = None,
    saved_steps: Mapping[str, int] | None = None,
) -> Table:
    """The plan as a table: run name, algorithm, env, perturbation, seed, budget, status.

    Args:
        plan: the expanded study.
        statuses: a run's status keyed by its name or its ``config_hash`` (the two cannot
            collide: names hold ``/``); runs in neither show ``new``.
        saved_steps: for unfinished runs with a saved training state, by name: the env steps
            it reached (a rerun continues from there); shown as a ``saved at`` column.
    """
    statuses = statuses or {}
    table = Table(title=f"{plan.name}: {len(plan.runs)} runs")
    columns = ["run", "algorithm", "env", "perturbation", "seed", "budget", "status"]
    if saved_steps is not None:
        columns.append("saved at")
    for column in columns:
        table.add_column(column, justify="right" if column in ("seed", "saved at") else "left")
    for run in plan.runs:
        status = statuses.get(run.config_hash) or statuses.get(run.name) or "new"
        style = STATUS_STYLES.get(status.lower(), "")
        # Text cells: names hold brackets (gravity=[0,0,-1.62]) that are not markup.
        cells = (run.name, run.algorithm, run.env_id, run.perturbation, run.seed, run.budget)
        row = [*(Text(str(cell)) for cell in cells), Text(status, style=style)]
        if saved_steps is not None:
            steps = saved_steps.get(run.name)
            row.append(Text("" if steps is None else f"{steps:,} steps"))
        table.add_row(*row)
    if plan.runs:
        table.caption = "evaluated on: " + ", ".join(plan.runs[0].eval_perturbations)
    return table
