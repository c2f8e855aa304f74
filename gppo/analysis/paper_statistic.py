"""The GPPO paper's own statistic of training, computed from a study's training episodes.

The paper (Cardenas-Cartagena and van der Lende, arXiv 2511.18214) reports per algorithm and
environment a "final IQM" that is not an evaluation: its authors' code takes, at one
training-episode index (10,000, for every environment), each run's return in that episode (the
stochastic behaviour policy's, as it trained), the interquartile mean of those returns over the
runs, and as its 95% interval the 2.5th and 97.5th percentiles of that IQM over 100 resamples of
the runs with replacement (a plain bootstrap, one environment at a time). With 3 runs the IQM
trims nothing: it is their plain mean.

A study's runs reach different episode counts within one env-step budget (short episodes early
in training, long ones later), so the index here is the last one *every* run compared reached:
one index for all algorithms on a task, as the paper uses one. The bootstrap draws from a
generator seeded by the report's seed and the task, so the report recomputes it to the bit
(the authors' code draws from an unseeded global RNG).

Frames are :attr:`gppo.analysis.frames.StudyFrames.training`: one row per training episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gppo.analysis.stats import derive_seed, iqm

#: The episode index of the paper's final IQM (its code's, for every environment).
PAPER_EPISODE = 10_000
#: Bootstrap resamples of the paper's interval.
PAPER_RESAMPLES = 100
#: The interval's coverage.
PAPER_CONFIDENCE = 0.95


@dataclass(frozen=True)
class EpisodeEstimate:
    """The paper's statistic for one algorithm on one task.

    Attributes:
        episode: the training-episode index the returns are taken at.
        returns: ``(runs,)`` each run's return in that episode, by seed.
        lengths: ``(runs,)`` each of those episodes' length.
        point: the IQM of ``returns`` over runs.
        low, high: its interval (:data:`PAPER_RESAMPLES` plain bootstrap resamples).
    """

    episode: int
    returns: np.ndarray
    lengths: np.ndarray
    point: float
    low: float
    high: float


def common_episode(training: pd.DataFrame, algorithms: Sequence[str]) -> int | None:
    """The last episode index that every run of ``algorithms`` in ``training`` (one task's
    rows) reached; ``None`` when one of them has no runs."""
    counts = []
    for algorithm in algorithms:
        rows = training[training["algorithm"] == algorithm]
        if rows.empty:
            return None
        counts.append(int(rows.groupby("seed")["episode"].max().min()))
    return min(counts) if counts else None


def plain_bootstrap(
    values: np.ndarray, resamples: int, rng: np.random.Generator
) -> tuple[float, float]:
    """The percentile interval (:data:`PAPER_CONFIDENCE`) of the IQM of ``values`` ``(runs,)``
    over ``resamples`` resamples of the runs with replacement."""
    picks = rng.integers(0, len(values), (resamples, len(values)))
    estimates = iqm(values[picks], axis=1)
    alpha = (1.0 - PAPER_CONFIDENCE) / 2
    low, high = np.percentile(estimates, [100 * alpha, 100 * (1 - alpha)])
    return float(low), float(high)


def at_episode(
    training: pd.DataFrame,
    algorithm: str,
    episode: int,
    *,
    seed: int,
    label: str,
    resamples: int = PAPER_RESAMPLES,
) -> EpisodeEstimate | None:
    """The paper's statistic of ``algorithm`` at ``episode`` over one task's ``training`` rows;
    ``None`` when no run of it reached that episode.

    Args:
        training: one task's rows of :attr:`~gppo.analysis.frames.StudyFrames.training`.
        algorithm: the row's algorithm (the study's name for the entry).
        episode: the index (1-based, as the frame numbers episodes).
        seed: the report's seed; with ``label`` it seeds the bootstrap.
        label: names the estimate (the task and algorithm).
        resamples: bootstrap resamples.
    """
    rows = training[(training["algorithm"] == algorithm) & (training["episode"] == episode)]
    if rows.empty:
        return None
    rows = rows.sort_values("seed")
    returns = rows["return"].to_numpy(dtype=np.float64)
    rng = np.random.default_rng(derive_seed(seed, f"paper-statistic/{label}"))
    low, high = plain_bootstrap(returns, resamples, rng)
    return EpisodeEstimate(
        episode,
        returns,
        rows["length"].to_numpy(dtype=np.int64),
        float(iqm(returns)),
        low,
        high,
    )
