"""What the agents did beside what they scored: which policies barely move.

A locomotion task can pay for standing still: Walker2d-v5 pays a healthy reward of +1 per step
alive (Hopper-v5 too, Humanoid-v5 +5), so a policy that stands upright for the 1000 steps of an
episode scores about 1000 whatever the gravity, and a robustness table would read it as robust.
The final evaluation's forward distance (the task's ``x_position`` at the episode's end minus
its start, ``StudyFrames.final["distance_mean"]``) tells such a policy apart.

In training, only each episode's return and length are recorded; on Walker2d-v5 and Hopper-v5
they give its forward distance too (:func:`training_distance`), so one can see *when* a run
stopped walking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gppo.analysis.frames import StudyFrames
from gppo.analysis.scores import label, rows_of, tasks

#: Below this mean forward distance (metres, per episode) a policy counts as barely moving.
#: Walker2d-v5 and Hopper-v5 step 0.008 s (frame skip 4 x 0.002 s), so a 1000-step episode
#: lasts 8 s, and 1 m in it is under 0.125 m/s; Humanoid-v5 (0.015 s a step, 15 s an episode)
#: would be under 0.07 m/s. A policy that walks covers several metres per episode.
STILL_DISTANCE = 1.0


def barely_moving(frames: StudyFrames, threshold: float = STILL_DISTANCE) -> pd.DataFrame:
    """The algorithm x task x evaluation perturbation cells whose policies barely move.

    A cell's distance is the mean over its runs of the final evaluation's mean forward
    distance (as the robustness table shows it); cells whose distance is NaN (a task without
    ``x_position``) are skipped.

    Returns:
        Columns ``algorithm``, ``task``, ``label``, ``eval_perturbation``, ``distance``,
        ``runs``: one row per cell whose distance is below ``threshold``, in the study's order
        (algorithms, then tasks, then evaluation perturbations).
    """
    keys = ["algorithm", "env", "train_perturbation", "eval_perturbation"]
    distance = frames.final.groupby(keys)["distance_mean"].agg(["mean", "size"])
    rows = []
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            for pert in frames.eval_perturbations:
                key = (algorithm, task.env, task.train_perturbation, pert)
                if key not in distance.index:
                    continue
                mean = float(distance.loc[key, "mean"])
                if math.isnan(mean) or mean >= threshold:
                    continue
                rows.append(
                    {
                        "algorithm": algorithm,
                        "task": task,
                        "label": label(frames, task),
                        "eval_perturbation": pert,
                        "distance": mean,
                        "runs": int(distance.loc[key, "size"]),
                    }
                )
    return pd.DataFrame(
        rows, columns=["algorithm", "task", "label", "eval_perturbation", "distance", "runs"]
    )


def measures_distance(frames: StudyFrames) -> bool:
    """Whether any final evaluation reports a forward distance (a locomotion task)."""
    return bool(frames.final["distance_mean"].astype(float).notna().any())


def still_runs(
    frames: StudyFrames, perturbation: str, threshold: float = STILL_DISTANCE
) -> pd.DataFrame:
    """The runs whose policy barely moves under ``perturbation``: one by one, since a cell's
    mean distance can hide them (two runs that stand and one that walks 14 m average 4.5 m).

    Returns:
        Columns ``algorithm``, ``label``, ``seed``, ``return_mean``, ``length_mean``,
        ``distance_mean``, ``of`` (the runs the cell has under ``perturbation``): one row per
        run whose final evaluation's mean forward distance is below ``threshold`` (NaN
        distances skipped), in the study's order of algorithms and tasks, then by seed.
    """
    columns = ["algorithm", "label", "seed", "return_mean", "length_mean", "distance_mean", "of"]
    final = frames.final[frames.final["eval_perturbation"] == perturbation]
    rows = []
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            cell = rows_of(final, algorithm, task).sort_values("seed", kind="stable")
            distance = cell["distance_mean"].astype(float)
            for r in cell[distance.notna() & (distance < threshold)].itertuples():
                rows.append(
                    {
                        "algorithm": algorithm,
                        "label": label(frames, task),
                        "seed": int(r.seed),
                        "return_mean": float(r.return_mean),
                        "length_mean": float(r.length_mean),
                        "distance_mean": float(r.distance_mean),
                        "of": len(cell),
                    }
                )
    return pd.DataFrame(rows, columns=columns)


@dataclass(frozen=True)
class RewardTravel:
    """The parts of a locomotion reward that give the distance travelled back from a return.

    Gymnasium's Walker2d-v5 and Hopper-v5 (default weights) pay per step
    ``(x' - x) / dt`` (forward weight 1), a healthy reward while healthy (not on the step that
    terminates the episode) and minus ``ctrl_weight * |a|^2``; so over an episode of ``n``
    steps ``distance = dt * (return - healthy * h + control cost)``, ``h`` the healthy steps
    (``n`` for an episode cut by the time limit, ``n - 1`` for one that terminated).
    """

    dt: float  # seconds per env step (frame skip 4 x 0.002 s)
    healthy: float  # the healthy reward per step
    ctrl_weight: float  # the control cost's weight on |a|^2
    time_limit: int  # an episode of this many steps was cut, not ended


#: The tasks whose training episodes' distance :func:`training_distance` can tell.
REWARD_TRAVEL: dict[str, RewardTravel] = {
    "Walker2d-v5": RewardTravel(dt=0.008, healthy=1.0, ctrl_weight=1e-3, time_limit=1000),
    "Hopper-v5": RewardTravel(dt=0.008, healthy=1.0, ctrl_weight=1e-3, time_limit=1000),
}


def training_distance(returns: np.ndarray, lengths: np.ndarray, travel: RewardTravel) -> np.ndarray:
    """``(n,)`` forward distance of episodes with ``returns (n,)`` and ``lengths (n,)``, from
    the reward (:class:`RewardTravel`), leaving the control cost out: a lower bound, short of
    the distance by ``dt * ctrl_weight * sum |a|^2``, under 0.05 m for a 1000-step episode of
    actions in ``[-1, 1]^6``, and by another ``dt * healthy`` (0.008 m) for an episode that
    terminated on the time limit's very step, which reads as cut
    (``tests/analysis/test_behaviour.py`` checks it against ``x_position``)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    healthy_steps = np.where(lengths >= travel.time_limit, lengths, lengths - 1.0)
    out: np.ndarray = travel.dt * (
        np.asarray(returns, dtype=np.float64) - travel.healthy * healthy_steps
    )
    return out


def distance_over_training(frames: StudyFrames, bins: int = 6) -> pd.DataFrame:
    """How far each algorithm's policies walked in training, bin by bin of env steps.

    For every task of :data:`REWARD_TRAVEL` trained on a step budget, the budget is cut into
    ``bins`` equal bins; a run's value in a bin is the mean :func:`training_distance` of its
    training episodes that ended there, and a cell's is the mean over its runs (a run with no
    episode ending in the bin is left out of it).

    Returns:
        Columns ``algorithm``, ``task``, ``label``, ``bin_start``, ``bin_end`` (env steps),
        ``distance`` (metres), ``runs`` (the runs with an episode in the bin) and ``length``
        (the mean episode length there), in the study's order of algorithms and tasks.
    """
    columns = ["algorithm", "task", "label", "bin_start", "bin_end", "distance", "runs", "length"]
    training = frames.training
    rows = []
    steps = frames.cells[frames.cells["budget_unit"] == "steps"]
    budgets = steps.groupby("env")["budget_amount"].max()
    for algorithm in frames.algorithms:
        for task in tasks(frames):
            travel = REWARD_TRAVEL.get(task.env)
            if travel is None or task.env not in budgets.index or training.empty:
                continue
            cell = rows_of(training, algorithm, task)
            if cell.empty:
                continue
            edges = np.linspace(0, int(budgets[task.env]), bins + 1).round().astype(int)
            cell = cell.assign(
                distance=training_distance(
                    cell["return"].to_numpy(), cell["length"].to_numpy(), travel
                ),
                bin=np.clip(
                    np.searchsorted(edges, cell["env_steps"], side="left") - 1, 0, bins - 1
                ),
            )
            per_run = cell.groupby(["bin", "seed"])[["distance", "length"]].mean()
            for b in range(bins):
                if b not in per_run.index.get_level_values("bin"):
                    continue
                runs = per_run.loc[b]
                rows.append(
                    {
                        "algorithm": algorithm,
                        "task": task,
                        "label": label(frames, task),
                        "bin_start": int(edges[b]),
                        "bin_end": int(edges[b + 1]),
                        "distance": float(runs["distance"].mean()),
                        "runs": len(runs),
                        "length": float(runs["length"].mean()),
                    }
                )
    return pd.DataFrame(rows, columns=columns)
