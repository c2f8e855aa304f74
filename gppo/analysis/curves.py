"""Learning and uncertainty curves: each run's training history on a common grid, and the IQM
over seeds at each point with a CI band.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gppo.analysis import stats
from gppo.analysis.frames import TRAIN_RETURN, StudyFrames
from gppo.analysis.scores import Task, label
from gppo.analysis.settings import Settings


def _binned(x: np.ndarray, v: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of ``v`` over the points with ``x`` in each ``(edges[i], edges[i+1]]``, carried
    forward over empty bins (NaN before the first point). ``-> (len(edges) - 1,)``."""
    bins = np.clip(np.searchsorted(edges, x, side="left") - 1, 0, len(edges) - 2)
    sums = np.bincount(bins, v, len(edges) - 1)
    counts = np.bincount(bins, minlength=len(edges) - 1)
    means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return np.asarray(pd.Series(means).ffill().to_numpy(float))


def curve_estimates(frames: StudyFrames, settings: Settings) -> pd.DataFrame:
    """IQM over seeds of each training metric along training, with a CI band.

    Training returns are plotted against episodes when the task's budget counts episodes,
    else against env steps; GPPO's uncertainty and calibration against env steps. Each run's
    history is averaged within ``curve_points`` equal bins up to the shortest run's end (empty
    bins carry the last value forward; points before every run has one are left out)."""
    units = frames.cells.groupby(["env", "train_perturbation"])["budget_unit"].first()
    binned: dict[tuple[str, str], dict[Task, np.ndarray]] = {}
    grids: dict[tuple[str, Task], tuple[str, np.ndarray]] = {}
    keys = ["metric", "env", "train_perturbation"]
    for (metric, env, pert), group in frames.curves.groupby(keys, sort=False):
        task = Task(str(env), str(pert))
        by_episode = metric == TRAIN_RETURN and units.get((env, pert)) == "episodes"
        axis = "episode" if by_episode else "env_steps"
        runs = dict(list(group.groupby(["algorithm", "seed"], sort=True)))
        end = min(float(g[axis].max()) for g in runs.values())
        edges = np.linspace(0.0, end, settings.curve_points + 1)
        grids[(str(metric), task)] = ("episodes" if by_episode else "env steps", edges)
        for algorithm in dict.fromkeys(str(a) for a, _ in runs):
            rows = [
                _binned(g[axis].to_numpy(float), g["value"].to_numpy(float), edges)
                for (a, _), g in runs.items()
                if a == algorithm
            ]
            binned.setdefault((str(metric), algorithm), {})[task] = np.stack(rows)
    out = []
    for (metric, algorithm), columns in binned.items():
        # Leading bins before some run's first point are NaN: filled backwards for the
        # bootstrap (which cannot take NaN) and left out of the curve.
        filled = {t: pd.DataFrame(m.T).bfill().to_numpy(float).T for t, m in columns.items()}
        estimates = stats.grouped_estimates(
            filled,
            lambda s: stats.iqm(s, 1)[:, None],
            reps=min(settings.curve_reps, settings.reps),
            seed=settings.seed,
            label=f"curve/{metric}/{algorithm}/",
            confidence=settings.confidence,
        )
        for task, matrix in columns.items():
            est = estimates[task]
            axis_name, edges = grids[(metric, task)]
            for i in np.flatnonzero(~np.isnan(matrix).any(axis=0)):
                out.append(
                    {
                        "metric": metric,
                        "algorithm": algorithm,
                        "task": task,
                        "label": label(frames, task),
                        "axis": axis_name,
                        "x": float(edges[i + 1]),
                        "point": float(est.point[0, i]),
                        "low": float(est.low[0, i]),
                        "high": float(est.high[0, i]),
                        "runs": matrix.shape[0],
                    }
                )
    return pd.DataFrame(out, columns=_CURVE_COLUMNS)


_CURVE_COLUMNS = [
    "metric",
    "algorithm",
    "task",
    "label",
    "axis",
    "x",
    "point",
    "low",
    "high",
    "runs",
]
