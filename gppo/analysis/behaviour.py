"""What the agents did beside what they scored: which policies barely move.

A locomotion task can pay for standing still: Walker2d-v5 pays a healthy reward of +1 per step
alive (Hopper-v5 too, Humanoid-v5 +5), so a policy that stands upright for the 1000 steps of an
episode scores about 1000 whatever the gravity, and a robustness table would read it as robust.
The final evaluation's forward distance (the task's ``x_position`` at the episode's end minus
its start, ``StudyFrames.final["distance_mean"]``) tells such a policy apart.
"""

from __future__ import annotations

import math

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
