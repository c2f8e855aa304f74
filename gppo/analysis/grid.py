"""The robustness grid's statistics: each run's worst case over the grid, and the heatmaps' data.

A study's ``evaluate_grid`` evaluates every trained model on each point of a grid of dynamics
scales (gravity x mass x friction), as RRLS (the Robust Reinforcement Learning Suite) does, and
the number it reports is the *worst case*: per run, the minimum over the grid's points of the
run's mean return at that point; only then is that aggregated over runs (seeds). Minimising
per run first matters: the minimum of the runs' pooled means per point (aggregate, then
minimise) is higher whenever different runs fail at different points.

Everything here reads :attr:`~gppo.analysis.frames.StudyFrames.grid` (one row per run and grid
point, :data:`~gppo.analysis.frames.GRID_COLUMNS`); the CIs come from the same seeded
stratified bootstrap as every other estimate (:func:`gppo.analysis.stats.grouped_estimates`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from gppo.analysis import stats
from gppo.analysis.frames import CELL_KEYS, StudyFrames
from gppo.analysis.scores import Task, label, rows_of
from gppo.analysis.settings import Settings

#: Columns of :func:`run_summaries`, one row per run.
RUN_COLUMNS = (
    *CELL_KEYS,
    "run_id",
    "points",  # grid points the run has a result for
    "worst",  # the minimum over those points of the point's mean return (RRLS's worst case)
    "worst_point",  # the point where it occurs (the first in grid order on a tie)
    "worst_length",  # the mean episode length at that point
    "worst_distance",  # the mean forward distance at that point (NaN without x_position)
    "grid_mean",  # the mean over the points of the point's mean return
)
#: The quantities of a run that :func:`grid_estimates` aggregates over runs.
QUANTITIES = ("worst", "grid_mean")
#: The statistics over runs of each quantity, in this order.
GRID_STATS = ("iqm", "mean")


def point_order(grid: pd.DataFrame) -> list[str]:
    """The grid's points in the study's grid order (the order they first appear in)."""
    return list(dict.fromkeys(str(p) for p in grid["grid_point"]))


def run_summaries(grid: pd.DataFrame) -> pd.DataFrame:
    """Each run's worst case and mean over the grid (:data:`RUN_COLUMNS`).

    Args:
        grid: rows of :data:`~gppo.analysis.frames.GRID_COLUMNS`, one per run and grid point.

    Returns:
        One row per run (per distinct cell keys and ``run_id``), in the order runs first
        appear in ``grid``.
    """
    order = {p: i for i, p in enumerate(point_order(grid))}
    rows = []
    for keys, group in grid.groupby([*CELL_KEYS, "run_id"], sort=False):
        group = group.iloc[np.argsort([order[str(p)] for p in group["grid_point"]], kind="stable")]
        returns = group["return_mean"].to_numpy(float)
        i = int(np.argmin(returns))  # the first minimum: the earliest point in grid order
        rows.append(
            {
                **dict(zip((*CELL_KEYS, "run_id"), keys, strict=True)),
                "points": len(returns),
                "worst": float(returns[i]),
                "worst_point": str(group["grid_point"].iloc[i]),
                "worst_length": float(group["length_mean"].iloc[i]),
                "worst_distance": float(group["distance_mean"].iloc[i]),
                "grid_mean": float(returns.mean()),
            }
        )
    return pd.DataFrame(rows, columns=list(RUN_COLUMNS))


def grid_tasks(frames: StudyFrames) -> list[Task]:
    """The tasks the grid evaluated (any run has a grid row), in the study's order."""
    have = set(zip(frames.grid["env"], frames.grid["train_perturbation"], strict=True))
    return [Task(e, p) for e in frames.envs for p in frames.train_perturbations if (e, p) in have]


def _statistics(s: np.ndarray) -> np.ndarray:
    """``(batch, runs, columns) -> (batch, 2, columns)``: the IQM and the mean over runs
    (:data:`GRID_STATS`)."""
    return np.stack([stats.iqm(s, 1), s.mean(axis=1)], axis=1)


def _most_frequent(points: Sequence[str], order: Sequence[str]) -> tuple[str, int]:
    """The point that occurs most often in ``points`` (the first in ``order`` on a tie), and
    how often; ``("", 0)`` for none."""
    if not points:
        return "", 0
    counts = {p: points.count(p) for p in order if p in points}
    best = max(counts.values())
    return next(p for p, n in counts.items() if n == best), best


def grid_estimates(frames: StudyFrames, settings: Settings) -> pd.DataFrame:
    """Per algorithm x task the grid evaluated: the worst case over the grid and the grid mean,
    aggregated over the runs (seeds).

    Each run contributes one worst case (the minimum over the grid's points of its mean return
    there) and one grid mean (the mean over the points); over the runs of an algorithm x task,
    the IQM and the mean of each, with CIs from one bootstrap per algorithm (runs resampled
    within each task; ``settings``' reps, seed and confidence).

    Returns:
        One row per algorithm x task with columns ``algorithm``, ``task``, ``label``,
        ``points`` (distinct points over the runs), ``runs``, ``partial_runs`` (runs with
        fewer points than that), ``<quantity>_<stat>`` with ``_low`` and ``_high`` for each of
        :data:`QUANTITIES` x :data:`GRID_STATS` (``worst_iqm``, ``worst_iqm_low``, ...,
        ``grid_mean_mean_high``), ``worst_point`` (where most runs have their worst case, the
        first in grid order on a tie) and ``worst_point_runs`` (how many), and ``worst_length``
        and ``worst_distance``: the mean over runs of the episode length and forward distance
        at each run's own worst point. Rows without runs hold NaN.
    """
    summaries = run_summaries(frames.grid)
    order = point_order(frames.grid)
    task_list = grid_tasks(frames)
    estimates: dict[tuple[str, Task, str], stats.Estimate] = {}
    for algorithm in frames.algorithms:
        columns = {
            (algorithm, task, quantity): rows_of(summaries, algorithm, task)
            .sort_values("seed", kind="stable")[quantity]
            .to_numpy(float)
            for task in task_list
            for quantity in QUANTITIES
        }
        estimates |= stats.grouped_estimates(
            columns,
            _statistics,
            reps=settings.reps,
            seed=settings.seed,
            label=f"grid/{algorithm}/",
            confidence=settings.confidence,
        )
    rows = []
    for algorithm in frames.algorithms:
        for task in task_list:
            runs = rows_of(summaries, algorithm, task)
            points = rows_of(frames.grid, algorithm, task)["grid_point"].nunique()
            worst, count = _most_frequent([str(p) for p in runs["worst_point"]], order)
            row: dict[str, Any] = {
                "algorithm": algorithm,
                "task": task,
                "label": label(frames, task),
                "points": int(points),
                "runs": len(runs),
                "partial_runs": int((runs["points"] < points).sum()),
            }
            for quantity in QUANTITIES:
                est = estimates.get((algorithm, task, quantity))
                for i, name in enumerate(GRID_STATS):
                    key = f"{quantity}_{name}"
                    row |= {
                        key: math.nan if est is None else float(est.point[i]),
                        f"{key}_low": math.nan if est is None else float(est.low[i]),
                        f"{key}_high": math.nan if est is None else float(est.high[i]),
                    }
            row |= {
                "worst_point": worst,
                "worst_point_runs": count,
                "worst_length": _mean(runs["worst_length"]),
                "worst_distance": _mean(runs["worst_distance"]),
            }
            rows.append(row)
    return pd.DataFrame(rows)


def _mean(values: pd.Series) -> float:
    """The mean, NaN for none (and NaN if any value is NaN)."""
    array = values.to_numpy(float)
    return float(array.mean()) if len(array) else math.nan


def axis_pairs(axes: Sequence[str]) -> list[tuple[str, str]]:
    """The pairs of axes a heatmap is drawn for, ``(x, y)``: all three for three axes (gravity
    x mass, gravity x friction, mass x friction), one for two, none for one."""
    return list(itertools.combinations(axes, 2))


def axis_means(grid: pd.DataFrame, algorithm: str, task: Task, axes: Sequence[str]) -> pd.Series:
    """The mean of the points' ``return_mean`` per value (combination) of ``axes``, over the
    algorithm's runs on the task and over the grid's other axes; indexed by the values of
    ``axes``, ascending."""
    rows = rows_of(grid, algorithm, task)
    return rows.groupby(list(axes))["return_mean"].mean().astype(float)


def heatmap(grid: pd.DataFrame, algorithm: str, task: Task, x: str, y: str) -> pd.DataFrame:
    """The data of one heatmap: ``(y values, x values)``, the mean of the points'
    ``return_mean`` over the algorithm's runs on the task and over the grid's third axis (the
    one that is neither ``x`` nor ``y``, if the grid spans it).

    Returns:
        A pivot table indexed by ``y``'s scales (ascending, index name ``y``) with one column
        per ``x`` scale (ascending, columns name ``x``); NaN where no run has the point.
    """
    return axis_means(grid, algorithm, task, (y, x)).unstack(x)
