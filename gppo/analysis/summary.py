"""Every estimate a report shows, computed once from the tidy frames as tidy frames.

Each function here returns a frame with one row per estimate (point, ``low`` and ``high`` of its
CI) that the tables and the figures both read, so a number in a figure is the number in the
table. Bootstraps are grouped (:func:`gppo.analysis.stats.grouped_estimates`): per algorithm,
every cell with equally many runs goes into one ``(runs, cells)`` matrix and one rliable call,
and the aggregates and the profile of an algorithm share one call
(:mod:`gppo.analysis.aggregates`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from gppo.analysis import stats
from gppo.analysis.aggregates import aggregate_estimates
from gppo.analysis.behaviour import distance_over_training
from gppo.analysis.curves import curve_estimates
from gppo.analysis.frames import StudyFrames
from gppo.analysis.grid import grid_estimates
from gppo.analysis.scores import (
    KNOWN_RETURN_RANGE,
    Matrix,
    Task,
    aggregate_matrix,
    by_cell,
    final_scores,
    label,
    normalisation,
    reference_perturbation,
    tasks,
    train_tail_scores,
)
from gppo.analysis.settings import Settings

#: ``(runs, columns) -> (m, columns)``: statistics of each column of a score matrix.
Stats = Callable[[np.ndarray], np.ndarray]


def _planned(frames: StudyFrames) -> dict[tuple[str, Task], int]:
    counts = frames.cells.groupby(["algorithm", "env", "train_perturbation"]).size()
    return {(str(a), Task(str(e), str(p))): int(n) for (a, e, p), n in counts.items()}


#: The statistics of every per-cell estimate, in this order.
CELL_STATS = ("iqm", "mean", "median", "og")
#: A cell estimate's key: (algorithm, task, evaluation perturbation or "" for the end of
#: training) -> its runs' scores and the estimates of :data:`CELL_STATS`.
CellKey = tuple[str, Task, str]
CellEstimates = dict[CellKey, tuple[np.ndarray, stats.Estimate]]
#: The evaluation-perturbation slot of a cell key that holds end-of-training scores.
TAIL = ""


def _cell_stats(gammas: np.ndarray) -> Stats:
    """``(batch, runs, columns) -> (batch, 4, columns)``: IQM, mean, median over runs, and the
    optimality gap to each column's ``gamma`` (meaningful only where the best return is known)."""

    def statistics(s: np.ndarray) -> np.ndarray:
        gap = gammas - np.minimum(s, gammas).mean(axis=1)
        return np.stack([stats.iqm(s, 1), s.mean(axis=1), np.median(s, axis=1), gap], axis=1)

    return statistics


def cell_estimates(frames: StudyFrames, settings: Settings) -> CellEstimates:
    """Every per-cell estimate of the report in one bootstrap per algorithm (and run count):
    the final scores under each evaluation perturbation and the end-of-training scores of
    each task. The final table and the robustness table both read these, so the same cell
    shows the same CI in both."""
    columns: dict[CellKey, np.ndarray] = {}
    for pert in frames.eval_perturbations:
        for (a, t), v in by_cell(final_scores(frames, pert)).items():
            columns[(a, t, pert)] = v
    for (a, t), v in by_cell(train_tail_scores(frames, settings.tail_fraction)).items():
        columns[(a, t, TAIL)] = v
    out: CellEstimates = {}
    for algorithm in frames.algorithms:
        by_runs: dict[int, list[CellKey]] = {}
        for key, values in columns.items():
            if key[0] == algorithm:
                by_runs.setdefault(len(values), []).append(key)
        for keys in by_runs.values():
            gammas = np.array([KNOWN_RETURN_RANGE.get(k[1].env, (0.0, 0.0))[1] for k in keys])
            estimates = stats.grouped_estimates(
                {k: columns[k] for k in keys},
                _cell_stats(gammas),
                reps=settings.reps,
                seed=settings.seed,
                label=f"cells/{algorithm}/",
                confidence=settings.confidence,
            )
            out |= {k: (columns[k], estimates[k]) for k in keys}
    return out


def _values(est: stats.Estimate | None, i: int, name: str) -> dict[str, float]:
    """``{name: point, name_low: low, name_high: high}`` of statistic ``i`` (NaN without)."""
    if est is None:
        return {name: math.nan, f"{name}_low": math.nan, f"{name}_high": math.nan}
    return {
        name: float(est.point[i]),
        f"{name}_low": float(est.low[i]),
        f"{name}_high": float(est.high[i]),
    }


def final_estimates(
    frames: StudyFrames, settings: Settings, cells: CellEstimates | None = None
) -> pd.DataFrame:
    """Per algorithm x task: IQM, mean and median of the runs' final scores with CIs, the
    optimality gap to the known best return where there is one, and the IQM of the runs'
    end-of-training scores (:func:`~gppo.analysis.scores.train_tail_scores`)."""
    cells = cell_estimates(frames, settings) if cells is None else cells
    reference = reference_perturbation(frames)
    planned = _planned(frames)
    rows = []
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            values, est = cells.get((algorithm, task, reference), (np.zeros(0), None))
            tail_values, tail = cells.get((algorithm, task, TAIL), (np.zeros(0), None))
            row: dict[str, Any] = {
                "algorithm": algorithm,
                "task": task,
                "label": label(frames, task),
                "planned": planned.get((algorithm, task), 0),
                "runs": len(values),
            }
            for i, name in enumerate(CELL_STATS):
                known = name != "og" or task.env in KNOWN_RETURN_RANGE
                row |= _values(est if known else None, i, name)
            row["tail_runs"] = len(tail_values)
            row |= _values(tail, 0, "tail_iqm")
            rows.append(row)
    return pd.DataFrame(rows)


def _with_mean(per_task: np.ndarray) -> np.ndarray:
    """``(batch, tasks) -> (batch, tasks + 1)``: the mean over tasks appended."""
    return np.concatenate([per_task, per_task.mean(axis=1, keepdims=True)], axis=1)


def improvement_estimates(frames: StudyFrames, settings: Settings) -> pd.DataFrame:
    """P(X > Y) of final scores for each pair of algorithms, per task and averaged over the
    tasks both have runs of (rliable's probability of improvement), with CIs."""
    scores = final_scores(frames)
    cells, all_tasks = by_cell(scores), tasks(frames)
    norm = normalisation(scores, all_tasks)
    rows = []
    for x, y in itertools.combinations(frames.algorithms, 2):
        matrix = aggregate_matrix(cells, (x, y), all_tasks, norm)
        if not matrix.tasks:
            continue
        est = stats.interval_estimates(
            (matrix.scores[x], matrix.scores[y]),
            lambda a, b: _with_mean(stats.improvement_probabilities(a, b)),
            reps=settings.reps,
            seed=settings.seed,
            label=f"improvement/{x}/{y}",
            confidence=settings.confidence,
        )
        labels = [label(frames, t) for t in matrix.tasks] + ["all tasks"]
        for i, task_label in enumerate(labels):
            rows.append(
                {
                    "x": x,
                    "y": y,
                    "task": task_label,
                    "point": est.point[i],
                    "low": est.low[i],
                    "high": est.high[i],
                    "runs_x": matrix.scores[x].shape[0],
                    "runs_y": matrix.scores[y].shape[0],
                    "tasks": len(matrix.tasks),
                }
            )
    return pd.DataFrame(
        rows, columns=["x", "y", "task", "point", "low", "high", "runs_x", "runs_y", "tasks"]
    )


def _behaviour(table: pd.DataFrame, key: tuple[str, str, str, str]) -> dict[str, float]:
    """``length`` and ``distance`` of one robustness row (NaN when the cell has no run)."""
    if key not in table.index:
        return {"length": math.nan, "distance": math.nan}
    row = table.loc[key]
    return {"length": float(row["length_mean"]), "distance": float(row["distance_mean"])}


def robustness_estimates(
    frames: StudyFrames, settings: Settings, cells: CellEstimates | None = None
) -> pd.DataFrame:
    """Per algorithm x task x evaluation perturbation: IQM of the runs' final mean returns
    with its CI, their mean and std over seeds, the IQM's change from the reference, and what
    the agents did beside what they scored: the mean episode length and forward distance over
    the runs (``length``, ``distance``; NaN where a task reports no ``x_position``), so that a
    robust return that comes from standing still shows as such."""
    cells = cell_estimates(frames, settings) if cells is None else cells
    reference = reference_perturbation(frames)
    scales = frames.final.groupby(["env", "eval_perturbation"])["gravity_scale"].first()
    behaviour = frames.final.groupby(
        ["algorithm", "env", "train_perturbation", "eval_perturbation"]
    )[["length_mean", "distance_mean"]].mean()
    rows = []
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            for pert in frames.eval_perturbations:
                values, est = cells.get((algorithm, task, pert), (np.zeros(0), None))
                iqm = _values(est, 0, "iqm")
                rows.append(
                    {
                        "algorithm": algorithm,
                        "task": task,
                        "label": label(frames, task),
                        "eval_perturbation": pert,
                        "gravity_scale": float(scales.get((task.env, pert), math.nan)),
                        "runs": len(values),
                        "iqm": iqm["iqm"],
                        "low": iqm["iqm_low"],
                        "high": iqm["iqm_high"],
                        "mean": float(values.mean()) if len(values) else math.nan,
                        "std": float(values.std()) if len(values) else math.nan,
                        **_behaviour(
                            behaviour, (algorithm, task.env, task.train_perturbation, pert)
                        ),
                    }
                )
    out = pd.DataFrame(rows)
    base = out[out["eval_perturbation"] == reference].set_index(["algorithm", "label"])["iqm"]
    nominal = np.array(
        [base.get((a, t), math.nan) for a, t in zip(out["algorithm"], out["label"], strict=True)],
        dtype=float,
    )
    out["change"] = out["iqm"].to_numpy(float) - nominal
    relative = np.full(len(out), math.nan)
    np.divide(
        100 * out["change"].to_numpy(float), np.abs(nominal), out=relative, where=nominal != 0
    )
    out["change_pct"] = relative
    return out


def evaluation_summary(frames: StudyFrames) -> pd.DataFrame:
    """Per algorithm x task: mean and std (ddof 0) of the final evaluation returns under the
    reference perturbation, all episodes of all seeds pooled; from ``evaluation.csv`` where
    every run has it, else exactly from the runs' mean and std (equal episodes per run)."""
    reference = reference_perturbation(frames)
    episodes = frames.episodes[frames.episodes["eval_perturbation"] == reference]
    finals = frames.final[frames.final["eval_perturbation"] == reference]
    keys = ["algorithm", "env", "train_perturbation"]
    rows = []
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            where = (algorithm, task.env, task.train_perturbation)
            summary = finals[(finals[keys] == where).all(axis=1)]
            eps = episodes[(episodes[keys] == where).all(axis=1)]
            row: dict[str, Any] = {
                "algorithm": algorithm,
                "task": task,
                "label": label(frames, task),
                "seeds": len(summary),
            }
            if len(summary) and set(eps["seed"]) >= set(summary["seed"]):
                values = eps["return"].to_numpy(float)
                row |= {"episodes": len(values), "mean": values.mean(), "std": values.std()}
                row["source"] = "evaluation.csv"
            elif len(summary):
                means = summary["return_mean"].to_numpy(float)
                second = (summary["return_std"].to_numpy(float) ** 2 + means**2).mean()
                mean = float(means.mean())
                row |= {
                    "episodes": math.nan,
                    "mean": mean,
                    "std": math.sqrt(max(second - mean**2, 0.0)),
                }
                row["source"] = "final metrics"
            else:
                row |= {"episodes": 0, "mean": math.nan, "std": math.nan, "source": ""}
            rows.append(row)
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Estimates:
    """Every estimate of a report (each a frame documented by the function that makes it;
    ``grid``: :func:`~gppo.analysis.grid.grid_estimates`, no rows without a grid;
    ``training_distance``: :func:`~gppo.analysis.behaviour.distance_over_training`, no rows
    without a task it can tell)."""

    final: pd.DataFrame
    aggregate: pd.DataFrame
    matrix: Matrix
    profiles: pd.DataFrame
    improvement: pd.DataFrame
    robustness: pd.DataFrame
    evaluation: pd.DataFrame
    curves: pd.DataFrame
    grid: pd.DataFrame = field(default_factory=pd.DataFrame)
    training_distance: pd.DataFrame = field(default_factory=pd.DataFrame)


def estimate_all(
    frames: StudyFrames, settings: Settings, on_stage: Callable[[str], None]
) -> Estimates:
    """All of a report's estimates, telling ``on_stage`` as each group starts."""
    on_stage(f"final performance and robustness: IQM, mean, median, {settings.reps:,} resamples")
    cells = cell_estimates(frames, settings)
    final = final_estimates(frames, settings, cells)
    robustness = robustness_estimates(frames, settings, cells)
    on_stage("aggregates over tasks and performance profiles")
    aggregate, profiles, matrix = aggregate_estimates(frames, settings)
    on_stage("probability of improvement between each pair of algorithms")
    improvement = improvement_estimates(frames, settings)
    evaluation = evaluation_summary(frames)
    reps = min(settings.curve_reps, settings.reps)
    on_stage(f"learning and uncertainty curves ({reps:,} resamples)")
    curves = curve_estimates(frames, settings)
    grid = pd.DataFrame()
    if not frames.grid.empty:
        on_stage(f"robustness grid: worst case and grid mean, {settings.reps:,} resamples")
        grid = grid_estimates(frames, settings)
    training_distance = distance_over_training(frames)
    return Estimates(
        final,
        aggregate,
        matrix,
        profiles,
        improvement,
        robustness,
        evaluation,
        curves,
        grid,
        training_distance,
    )
