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
import pandas as pd

from gppo.analysis import scores as scores_of
from gppo.analysis import stats
from gppo.analysis.document import Section
from gppo.analysis.formatting import interval
from gppo.analysis.frames import StudyFrames
from gppo.analysis.settings import Settings
from gppo.analysis.stats import iqm
from gppo.analysis.tables import Table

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


def seeds_data(frames: StudyFrames, perturbation: str, settings: Settings) -> pd.DataFrame:
    """Per task and pair of algorithms with runs of both (in the study's order): the seeds
    the pair needs by the final scores on ``perturbation`` (each run's final evaluation mean
    return, the report's score), the separation shares evaluated, and the probability of
    improvement at the observed runs with its stratified-bootstrap CI.

    Columns: ``task`` (the task's label in the report), ``env``, ``train_perturbation``,
    ``first``, ``second``, ``runs_first``, ``runs_second``, ``seeds`` (``0`` where not within
    :data:`SEED_COUNTS`), ``largest`` (the largest count searched),
    ``separation_at_largest``, ``improvement``, ``improvement_low``, ``improvement_high``.
    """
    final = frames.final[frames.final["eval_perturbation"] == perturbation]
    rows = []
    for (env, pert), task in final.groupby(["env", "train_perturbation"], sort=False):
        scores = {
            name: runs.sort_values("seed")["return_mean"].to_numpy(dtype=np.float64)[:, None]
            for name, runs in task.groupby("algorithm", sort=False)
        }
        present = [a for a in frames.algorithms if a in scores]
        for i, first in enumerate(present):
            for second in present[i + 1 :]:
                a, b = scores[first], scores[second]
                answer = seeds_to_separate(a, b, seed=settings.seed)
                estimate = f"seeds/{env}/{pert}/{first}/{second}"
                improvement = stats.interval_estimates(
                    (a, b),
                    lambda x, y: stats.improvement_probabilities(x, y),
                    reps=settings.reps,
                    seed=settings.seed,
                    label=estimate,
                    confidence=settings.confidence,
                )
                rows.append(
                    {
                        "task": scores_of.label(frames, scores_of.Task(str(env), str(pert))),
                        "env": env,
                        "train_perturbation": pert,
                        "first": first,
                        "second": second,
                        "runs_first": len(a),
                        "runs_second": len(b),
                        "seeds": answer.seeds or 0,
                        "largest": SEED_COUNTS[-1],
                        "separation_at_largest": answer.separation[SEED_COUNTS[-1]],
                        "improvement": float(improvement.point[0]),
                        "improvement_low": float(improvement.low[0]),
                        "improvement_high": float(improvement.high[0]),
                    }
                )
    return pd.DataFrame(rows, columns=list(SEEDS_COLUMNS))


#: The columns of :func:`seeds_data`.
SEEDS_COLUMNS = (
    "task",
    "env",
    "train_perturbation",
    "first",
    "second",
    "runs_first",
    "runs_second",
    "seeds",
    "largest",
    "separation_at_largest",
    "improvement",
    "improvement_low",
    "improvement_high",
)


def seeds_table(data: pd.DataFrame, perturbation: str) -> Table:
    """:func:`seeds_data` as a report table."""
    display = pd.DataFrame(
        {
            "task": list(data["task"]),
            "X vs Y": [f"{a} vs {b}" for a, b in zip(data["first"], data["second"], strict=True)],
            "runs": [
                f"{a} / {b}" for a, b in zip(data["runs_first"], data["runs_second"], strict=True)
            ],
            "P(X > Y)": [
                interval(p, lo, hi, 2, 2)
                for p, lo, hi in zip(
                    data["improvement"],
                    data["improvement_low"],
                    data["improvement_high"],
                    strict=True,
                )
            ],
            "seeds to separate the IQMs": [
                str(int(n)) if n else f"more than {int(top)}"
                for n, top in zip(data["seeds"], data["largest"], strict=True)
            ],
        }
    )
    return Table(
        "seeds",
        f"How many seeds each comparison needs (final scores on {perturbation})",
        data,
        display,
        (
            f"Seeds per algorithm at which {POWER:.0%} of simulated studies, each drawing that "
            "many runs with replacement from the observed ones, have IQM intervals (95%, "
            f"stratified bootstrap of {RESAMPLES} resamples) that do not overlap; "
            f"{DRAWS} simulated studies per count, counts searched among "
            f"{', '.join(map(str, SEED_COUNTS))}.",
        ),
    )


def seeds_section(table: Table) -> Section:
    """What the seeds table says and how it is computed, in words a reader can check."""
    data = table.data
    unresolved = data[data["seeds"] == 0]
    return Section(
        "How many seeds",
        (
            "Would more seeds have told the algorithms apart? For each pair of algorithms on "
            "each task, larger studies are simulated from the runs themselves: a study of n "
            "seeds draws n runs of each algorithm with replacement from its observed runs, and "
            "its two IQM intervals are computed as this report computes them. The table gives "
            f"the smallest n at which {POWER:.0%} of {DRAWS} such studies have intervals that do "
            "not overlap, and the probability of improvement of the observed runs. It takes the "
            "observed runs for the whole truth about each algorithm, so with few runs the "
            "answer is a guide to the next study's size, not a promise; scores that are the "
            "same for both algorithms never separate.",
            *(
                (
                    f"{len(unresolved)} of {len(data)} comparisons would not separate even at "
                    f"{SEED_COUNTS[-1]} seeds.",
                )
                if len(unresolved)
                else ()
            ),
        ),
        (table,),
    )
