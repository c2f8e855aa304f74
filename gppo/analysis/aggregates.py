"""The aggregates over tasks: the normalised final scores of every task of an algorithm, taken
together (rliable's median, IQM, mean and optimality gap, and the performance profile), from
one bootstrap per algorithm."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gppo.analysis import stats
from gppo.analysis.frames import StudyFrames
from gppo.analysis.scores import (
    Matrix,
    aggregate_matrix,
    by_cell,
    final_scores,
    normalisation,
    tasks,
)
from gppo.analysis.settings import Settings

#: Thresholds of the performance profiles, on the normalised scale.
PROFILE_TAUS = np.linspace(0.0, 1.0, 101)


def aggregate_estimates(
    frames: StudyFrames, settings: Settings
) -> tuple[pd.DataFrame, pd.DataFrame, Matrix]:
    """Over all tasks, per algorithm, with CIs, from one bootstrap per algorithm:

    - the median, IQM and mean (and the optimality gap where every task's best return is
      known) of the normalised final scores: columns algorithm, metric, point, low, high, runs;
    - the performance profile, the share of runs x tasks whose normalised score exceeds each
      threshold of :data:`PROFILE_TAUS`: columns algorithm, tau, point, low, high;

    and the normalised score matrix they share.
    """
    scores = final_scores(frames)
    matrix = aggregate_matrix(
        by_cell(scores), frames.algorithms, tasks(frames), normalisation(scores, tasks(frames))
    )
    names = ["median", "iqm", "mean"] + (["og"] if matrix.known else [])

    def statistics(s: np.ndarray) -> np.ndarray:
        """``(batch, runs, tasks) -> (batch, len(names) + len(PROFILE_TAUS))``."""
        values = [
            stats.aggregate_median(s),
            stats.pooled_iqm(s),
            stats.aggregate_mean(s),
            stats.optimality_gap(s),
        ]
        metrics = np.stack(values[: len(names)], axis=1)
        return np.concatenate([metrics, stats.score_profile(s, PROFILE_TAUS)], axis=1)

    rows, profile = [], []
    for algorithm in frames.algorithms if matrix.tasks else ():
        est = stats.interval_estimates(
            matrix.scores[algorithm],
            statistics,
            reps=settings.reps,
            seed=settings.seed,
            label=f"aggregate/{algorithm}",
            confidence=settings.confidence,
        )
        runs = matrix.scores[algorithm].shape[0]
        for i, name in enumerate(names):
            rows.append(
                {
                    "algorithm": algorithm,
                    "metric": name,
                    "point": est.point[i],
                    "low": est.low[i],
                    "high": est.high[i],
                    "runs": runs,
                }
            )
        k = len(names)
        for j, tau in enumerate(PROFILE_TAUS):
            profile.append(
                {
                    "algorithm": algorithm,
                    "tau": tau,
                    "point": est.point[k + j],
                    "low": est.low[k + j],
                    "high": est.high[k + j],
                }
            )
    return (
        pd.DataFrame(rows, columns=["algorithm", "metric", "point", "low", "high", "runs"]),
        pd.DataFrame(profile, columns=["algorithm", "tau", "point", "low", "high"]),
        matrix,
    )
