"""How many seeds a comparison needs: the seed count at which two algorithms' IQM intervals
would be expected to separate, estimated from the runs' own scores.

The question a study with overlapping intervals leaves open is whether more seeds would have
told the algorithms apart. The answer here is a simulation of larger studies from the observed
ones: a study of ``n`` seeds is simulated by drawing ``n`` runs with replacement from each
algorithm's observed runs, task by task (a stratified resample, as the report's own CIs
resample), and its IQM intervals are computed as the report computes them (percentile
stratified bootstrap, 95%). The two intervals *separate* when they do not overlap. The seeds
needed are the smallest count of :data:`SEED_COUNTS` at which at least :data:`POWER` of the
simulated studies separate; ``None`` when not even the largest does (identical distributions
never do, whatever ``n``).

It reads the observed runs as the whole truth about each algorithm: with 3 or 5 runs the answer
is itself uncertain, a guide to the size of the next study rather than a promise.

Shapes follow :mod:`gppo.analysis.stats`: scores are ``(runs, tasks)``. Randomness comes from a
``numpy.random.Generator`` seeded per seed count, so the answer does not depend on which counts
were evaluated before it, and a report recomputes it to the bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gppo.analysis.stats import iqm

#: Seed counts a simulated study may have, in increasing order.
SEED_COUNTS = (3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 70, 100)
#: Share of simulated studies that must separate: the power of the larger study.
POWER = 0.8
#: Simulated studies per seed count.
DRAWS = 200
#: Bootstrap resamples of each simulated study's intervals.
RESAMPLES = 500
#: Coverage of each interval (the report's).
CONFIDENCE = 0.95
#: Scores held in memory at once by the simulation (bounds its memory, not its result).
_CHUNK = 4_000_000


@dataclass(frozen=True)
class SeedsNeeded:
    """The answer for one pair of algorithms on one set of tasks.

    Attributes:
        seeds: the smallest seed count of the searched counts at which at least ``power`` of
            the simulated studies separate; ``None`` if none does.
        separation: the share of simulated studies that separate, for each seed count that
            was evaluated (the search evaluates a few, not all).
        power: the share asked for.
    """

    seeds: int | None
    separation: dict[int, float]
    power: float


def _simulated_intervals(
    scores: np.ndarray, n: int, rng: np.random.Generator, draws: int, resamples: int
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper IQM bounds ``(draws,)`` of ``draws`` simulated studies of ``n`` seeds
    drawn from ``scores`` ``(runs, tasks)``."""
    runs, tasks = scores.shape
    alpha = (1.0 - CONFIDENCE) / 2
    lows, highs = np.empty(draws), np.empty(draws)
    per_draw = resamples * n * tasks
    step = max(1, _CHUNK // per_draw)
    columns = np.arange(tasks)
    for start in range(0, draws, step):
        count = min(step, draws - start)
        # A simulated study: n runs of each task, drawn from that task's observed runs.
        study = scores[rng.integers(0, runs, (count, n, tasks)), columns]
        # Its bootstrap: n of its n runs per task, again with replacement.
        picks = rng.integers(0, n, (count, resamples, n, tasks))
        resampled = np.take_along_axis(study[:, None], picks, axis=2)
        estimates = iqm(resampled.reshape(count, resamples, n * tasks), axis=2)
        low, high = np.percentile(estimates, [100 * alpha, 100 * (1 - alpha)], axis=1)
        lows[start : start + count], highs[start : start + count] = low, high
    return lows, highs


def separation_probability(
    a: np.ndarray,
    b: np.ndarray,
    n: int,
    *,
    seed: int = 0,
    draws: int = DRAWS,
    resamples: int = RESAMPLES,
) -> float:
    """Share of simulated studies of ``n`` seeds per algorithm whose IQM intervals do not
    overlap.

    Args:
        a, b: the observed scores ``(runs_a, tasks)`` and ``(runs_b, tasks)``, the same tasks.
        n: the simulated studies' seed count.
        seed: seeds the simulation (with ``n``).
        draws: simulated studies.
        resamples: bootstrap resamples of each simulated study's intervals.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"scores must be (runs, tasks) with the same tasks: {a.shape}, {b.shape}")
    if len(a) == 0 or len(b) == 0:
        raise ValueError("each algorithm needs at least one run")
    rng = np.random.default_rng([seed, n])
    low_a, high_a = _simulated_intervals(a, n, rng, draws, resamples)
    low_b, high_b = _simulated_intervals(b, n, rng, draws, resamples)
    apart = (low_a > high_b) | (low_b > high_a)
    return float(apart.mean())


def seeds_to_separate(
    a: np.ndarray,
    b: np.ndarray,
    *,
    counts: Sequence[int] = SEED_COUNTS,
    power: float = POWER,
    seed: int = 0,
    draws: int = DRAWS,
    resamples: int = RESAMPLES,
) -> SeedsNeeded:
    """The smallest of ``counts`` at which at least ``power`` of simulated studies separate
    (see the module docstring).

    The separation share grows with the seed count (the intervals narrow about as
    ``1/sqrt(n)`` while the IQMs' difference stays), so the counts are searched by bisection:
    the largest first (if it does not separate, no smaller one is tried), then halves. At 3
    or 4 seeds it need not grow: a simulated study that drew one run several times has a
    bootstrap interval of nearly a point, which separates easily; the bisection may then
    answer a count a little above the smallest that would do.

    Args:
        a, b: the observed scores ``(runs_a, tasks)`` and ``(runs_b, tasks)``.
        counts: the seed counts to search, increasing.
        power, seed, draws, resamples: as the module's constants and
            :func:`separation_probability`.
    """
    ordered = sorted(set(int(c) for c in counts))
    if not ordered or ordered[0] < 1:
        raise ValueError(f"seed counts must be positive: {list(counts)}")
    seen: dict[int, float] = {}

    def share(n: int) -> float:
        if n not in seen:
            seen[n] = separation_probability(a, b, n, seed=seed, draws=draws, resamples=resamples)
        return seen[n]

    if share(ordered[-1]) < power:
        return SeedsNeeded(None, dict(sorted(seen.items())), power)
    lo, hi = 0, len(ordered) - 1  # ordered[hi] separates; find the first that does
    while lo < hi:
        mid = (lo + hi) // 2
        if share(ordered[mid]) >= power:
            hi = mid
        else:
            lo = mid + 1
    return SeedsNeeded(ordered[hi], dict(sorted(seen.items())), power)
