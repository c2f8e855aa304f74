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
from gppo.analysis.scores import label, tasks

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
