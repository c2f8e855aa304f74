"""Score matrices from the tidy frames: which number of a run is its score, and normalisation.

A *task* is one (environment, training perturbation); a run's *final score* is its final
evaluation's mean return under the reference perturbation (``nominal`` where the study
evaluates it, else the study's first evaluation perturbation), so runs trained under other
dynamics are scored on the same dynamics as the rest; how they fare elsewhere is the
robustness table's business.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gppo.analysis.frames import TRAIN_RETURN, StudyFrames

#: Return ranges known exactly, by env id: (worst, best). InvertedPendulum pays 1 per step for
#: at most 1000 steps. Other tasks have no published maximum; their scores are normalised by
#: the study's own runs (see :func:`normalisation`).
KNOWN_RETURN_RANGE: Mapping[str, tuple[float, float]] = {
    "InvertedPendulum-v4": (0.0, 1000.0),
    "InvertedPendulum-v5": (0.0, 1000.0),
}


@dataclass(frozen=True, order=True)
class Task:
    """One environment trained under one perturbation."""

    env: str
    train_perturbation: str

    def label(self, several_trainings: bool) -> str:
        """``Walker2d-v5``, or ``Walker2d-v5 / trained gravity=0.5`` when the study trains
        under several perturbations."""
        if not several_trainings:
            return self.env
        return f"{self.env} / trained {self.train_perturbation}"


def tasks(frames: StudyFrames) -> list[Task]:
    """The study's tasks in its own order (environments outer, training perturbations inner)."""
    return [Task(e, p) for e in frames.envs for p in frames.train_perturbations]


def label(frames: StudyFrames, task: Task) -> str:
    """The task's label in this study's tables and figures."""
    return task.label(len(frames.train_perturbations) > 1)


def rows_of(frame: pd.DataFrame, algorithm: str, task: Task) -> pd.DataFrame:
    """The rows of ``frame`` (any frame keyed by the cell keys) of one algorithm on one task."""
    where = (
        (frame["algorithm"] == algorithm)
        & (frame["env"] == task.env)
        & (frame["train_perturbation"] == task.train_perturbation)
    )
    return frame[where]


def reference_perturbation(frames: StudyFrames) -> str:
    """The evaluation perturbation that scores a run: ``nominal`` if evaluated, else the first."""
    return "nominal" if "nominal" in frames.eval_perturbations else frames.eval_perturbations[0]


def final_scores(frames: StudyFrames, perturbation: str | None = None) -> pd.DataFrame:
    """One row per run with a final evaluation under ``perturbation`` (default: the reference):
    the cell keys and ``score`` (its final mean return), sorted by seed."""
    text = perturbation or reference_perturbation(frames)
    rows = frames.final[frames.final["eval_perturbation"] == text]
    out = rows[["algorithm", "env", "train_perturbation", "seed", "return_mean"]]
    return out.rename(columns={"return_mean": "score"}).sort_values("seed", kind="stable")


def train_tail_scores(frames: StudyFrames, fraction: float) -> pd.DataFrame:
    """One row per run with training returns: ``score`` is the mean return of the training
    episodes that ended in the last ``fraction`` of its budget (env steps past
    ``(1 - fraction) * budget`` for a step budget, episode numbers past it for an episode
    budget), or of its last episode if none did; sorted by seed."""
    keys = ["algorithm", "env", "train_perturbation", "seed"]
    curves = frames.curves[frames.curves["metric"] == TRAIN_RETURN]
    budgets = frames.cells[[*keys, "budget_unit", "budget_amount"]]
    rows = curves.merge(budgets, on=keys, how="left")
    position = np.where(rows["budget_unit"] == "episodes", rows["episode"], rows["env_steps"])
    rows = rows.assign(late=position > (1.0 - fraction) * rows["budget_amount"].to_numpy(float))
    rows = rows.sort_values([*keys, "episode"], kind="stable")
    last = rows.groupby(keys, sort=False)["episode"].transform("max") == rows["episode"]
    tail = rows[rows["late"] | last]
    late = tail.groupby(keys, sort=False)["late"].transform("any")
    tail = tail[tail["late"] | ~late]  # the last episode counts only if none ended late
    out = tail.groupby(keys, sort=False)["value"].mean().reset_index()
    return out.rename(columns={"value": "score"}).sort_values("seed", kind="stable")


def by_cell(scores: pd.DataFrame) -> dict[tuple[str, Task], np.ndarray]:
    """``(algorithm, task) -> (runs,)`` scores in seed order."""
    out: dict[tuple[str, Task], np.ndarray] = {}
    for (algorithm, env, pert), group in scores.groupby(
        ["algorithm", "env", "train_perturbation"], sort=False
    ):
        out[(str(algorithm), Task(str(env), str(pert)))] = group["score"].to_numpy(float)
    return out


def normalisation(
    scores: pd.DataFrame, task_list: Sequence[Task]
) -> dict[Task, tuple[float, float, bool]]:
    """Per task ``(low, high, known)``: scores map to ``(x - low) / (high - low)``.

    Where the env's return range is known (:data:`KNOWN_RETURN_RANGE`) that range is used
    (``known``: True, and 1 means optimal, so the optimality gap applies); elsewhere the
    lowest and highest final score of any run of the task, whatever the algorithm (0 is the
    study's worst run and 1 its best).
    """
    out = {}
    for task in task_list:
        if task.env in KNOWN_RETURN_RANGE:
            low, high = KNOWN_RETURN_RANGE[task.env]
            out[task] = (low, high, True)
            continue
        values = scores[
            (scores["env"] == task.env) & (scores["train_perturbation"] == task.train_perturbation)
        ]["score"]
        low = float(values.min()) if len(values) else math.nan
        high = float(values.max()) if len(values) else math.nan
        out[task] = (low, high, False)
    return out


def normalise(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """``(values - low) / (high - low)``; all zeros when the range is empty."""
    span = high - low
    return (values - low) / span if span > 0 else np.zeros_like(values)


@dataclass(frozen=True)
class Matrix:
    """A rectangular ``(runs, tasks)`` score matrix per algorithm, for aggregates over tasks.

    Attributes:
        tasks: the tasks every algorithm has a finished run of, in study order.
        scores: per algorithm, its ``(runs, tasks)`` normalised scores; a task's column holds
            the algorithm's lowest-seed runs, as many as its least-run task has.
        dropped: per algorithm, runs left out to make the matrix rectangular.
        known: whether every task's normalisation range is known (the optimality gap applies).
    """

    tasks: tuple[Task, ...]
    scores: dict[str, np.ndarray]
    dropped: dict[str, int]
    known: bool


def aggregate_matrix(
    cells: Mapping[tuple[str, Task], np.ndarray],
    algorithms: Sequence[str],
    task_list: Sequence[Task],
    norm: Mapping[Task, tuple[float, float, bool]],
) -> Matrix:
    """The normalised matrix the aggregate estimates, profiles and comparisons share."""
    present = [t for t in task_list if all(len(cells.get((a, t), ())) > 0 for a in algorithms)]
    scores, dropped = {}, {}
    for algorithm in algorithms:
        columns = [cells[(algorithm, t)] for t in present]
        n = min((len(c) for c in columns), default=0)
        dropped[algorithm] = sum(len(c) - n for c in columns)
        scores[algorithm] = (
            np.stack(
                [normalise(c[:n], *norm[t][:2]) for c, t in zip(columns, present, strict=True)],
                axis=1,
            )
            if present
            else np.zeros((0, 0))
        )
    return Matrix(tuple(present), scores, dropped, all(norm[t][2] for t in present))
