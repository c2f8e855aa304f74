"""Small pure statistics over score arrays, and rliable's stratified bootstrap made reproducible.

Shapes follow rliable: a score array is ``(num_runs, num_tasks, ...)``; a run is one seed, a
task one (environment, training perturbation). The aggregates are rliable's definitions,
vectorised: rliable's ``aggregate_iqm`` calls ``scipy.stats.trim_mean``, which costs ~0.3 ms per
call under SciPy 1.17 against ~20 us for the sort below, and a bootstrap calls it once per
resample (50,000 times). ``tests/test_analysis_stats.py`` checks each against rliable's and
SciPy's own.

Reproducibility (docs/design.md): rliable's bootstrap draws its indices from NumPy's *global* RNG
(``np.random.choice``), whatever ``random_state`` says. :func:`interval_estimates` therefore
seeds the global RNG inside a save/restore block around each call, with a seed derived from the
report's seed and a label of the estimate, so an estimate does not depend on what else was
computed before it, and the caller's global RNG state is left as it was.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Hashable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from rliable import library as rly

#: The interquartile mean trims this share of the scores at each end (rliable, SciPy).
IQM_TRIM = 0.25

FloatArray = np.ndarray
K = TypeVar("K", bound=Hashable)


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its confidence interval, all of one shape ``(k,)``."""

    point: FloatArray
    low: FloatArray
    high: FloatArray


def derive_seed(seed: int, label: str) -> int:
    """A 32-bit seed for one estimate: the report's ``seed`` and the estimate's ``label``."""
    digest = hashlib.sha256(f"{seed}/{label}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


@contextmanager
def global_rng_seeded(seed: int) -> Iterator[None]:
    """Seed NumPy's global RNG for the block, then put back the state it had before."""
    # The legacy global RNG on purpose: it is what rliable's bootstrap draws from.
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm(scores: FloatArray, axis: int | None = None) -> FloatArray:
    """Interquartile mean: the mean of the scores left after cutting ``int(0.25 n)`` of the
    ``n`` scores from each end, as ``scipy.stats.trim_mean(scores, 0.25, axis)``.

    Args:
        scores: any shape; ``axis=None`` trims over all of it (rliable's ``aggregate_iqm``).
    """
    values = np.asarray(scores, dtype=np.float64)
    if axis is None:
        values, axis = values.reshape(-1), 0
    n = values.shape[axis]
    cut = int(IQM_TRIM * n)
    ordered = np.sort(values, axis=axis)
    return np.asarray(np.take(ordered, np.arange(cut, n - cut), axis=axis).mean(axis=axis))


def task_iqm(scores: FloatArray) -> FloatArray:
    """IQM over runs of each task and trailing index: ``(runs, tasks, ...) -> (tasks * ...)``."""
    return iqm(scores, axis=0).reshape(-1)


def aggregate_median(scores: FloatArray) -> float:
    """Median over tasks of the per-task mean score (rliable). ``scores: (runs, tasks)``."""
    return float(np.median(np.mean(scores, axis=0)))


def aggregate_mean(scores: FloatArray) -> float:
    """Mean over tasks of the per-task mean score (rliable). ``scores: (runs, tasks)``."""
    return float(np.mean(np.mean(scores, axis=0)))


def optimality_gap(scores: FloatArray, gamma: float = 1.0) -> float:
    """How far scores fall short of ``gamma``, scores above it counting as ``gamma`` (rliable).
    ``scores: (runs, tasks)``, normalised so that ``gamma`` is the target."""
    return float(gamma - np.mean(np.minimum(scores, gamma)))


def improvement_probabilities(x: FloatArray, y: FloatArray) -> FloatArray:
    """P(X > Y) per task, ties counting one half: the Mann-Whitney U statistic of the runs of
    ``x`` against those of ``y`` over ``n_x n_y`` (rliable's ``probability_of_improvement``
    before its mean over tasks).

    Args:
        x: ``(runs_x, tasks)``.
        y: ``(runs_y, tasks)``, the same tasks.

    Returns:
        ``(tasks,)``.
    """
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return np.asarray(greater + 0.5 * ties)


def score_profile(scores: FloatArray, taus: FloatArray) -> FloatArray:
    """The fraction of all runs' scores above each threshold (rliable's score distribution).

    Args:
        scores: ``(runs, tasks)``.
        taus: ``(k,)`` thresholds.

    Returns:
        ``(k,)``.
    """
    return np.asarray((scores.reshape(-1, 1) > taus.reshape(1, -1)).mean(axis=0))


def interval_estimates(
    scores: FloatArray | tuple[FloatArray, ...],
    func: Callable[..., FloatArray],
    *,
    reps: int,
    seed: int,
    label: str,
    confidence: float = 0.95,
) -> Estimate:
    """``func`` of the scores with a percentile stratified-bootstrap CI (rliable's
    ``get_interval_estimates``), seeded by ``(seed, label)`` (see the module docstring).

    Args:
        scores: one ``(runs, tasks, ...)`` array, resampled over runs within each task
            (and each trailing index); or a tuple of such arrays with the same tasks, each
            resampled independently (for a comparison of two algorithms).
        func: maps the scores (the tuple as separate arguments) to a ``(k,)`` array.
        reps: bootstrap resamples.
        seed: the report's seed.
        label: names the estimate; equal labels get equal resamples.
        confidence: the CI's coverage.
    """
    data: Mapping[str, FloatArray | list[FloatArray]] = {
        "x": list(scores) if isinstance(scores, tuple) else scores
    }
    with global_rng_seeded(derive_seed(seed, label)):
        points, intervals = rly.get_interval_estimates(
            data, func, reps=reps, confidence_interval_size=confidence
        )
    point = np.asarray(points["x"], dtype=np.float64).reshape(-1)
    interval = np.asarray(intervals["x"], dtype=np.float64).reshape(2, -1)
    return Estimate(point, interval[0], interval[1])


def grouped_estimates(
    columns: Mapping[K, FloatArray],
    statistics: Callable[[FloatArray], FloatArray],
    *,
    reps: int,
    seed: int,
    label: str,
    confidence: float = 0.95,
) -> dict[K, Estimate]:
    """Per-column statistics with CIs, in one :func:`interval_estimates` call per group of
    columns of equal shape.

    rliable resamples the runs of each task (column) independently, so a column's CI has the
    same distribution as from a call of its own; grouping saves the per-call overhead, which
    at 50,000 resamples is seconds.

    Args:
        columns: per key, one task's runs: ``(runs,)`` or ``(runs, points)``.
        statistics: ``(runs, columns, ...) -> (m, columns, ...)``: ``m`` statistics per column.
        reps, seed, confidence: as :func:`interval_estimates`.
        label: names the estimates; a group's label adds its keys.

    Returns:
        Per key (with at least one run) an estimate of shape ``(m, ...)``.
    """
    groups: dict[tuple[int, ...], list[K]] = {}
    for key, values in columns.items():
        if len(values):
            groups.setdefault(values.shape, []).append(key)
    out: dict[K, Estimate] = {}
    for keys in groups.values():
        stacked = np.stack([columns[k] for k in keys], axis=1)
        shape = statistics(stacked).shape
        est = interval_estimates(
            stacked,
            lambda s: statistics(s).reshape(-1),
            reps=reps,
            seed=seed,
            label=label + "|".join(map(str, keys)),
            confidence=confidence,
        )
        point, low, high = (a.reshape(shape) for a in (est.point, est.low, est.high))
        for i, key in enumerate(keys):
            out[key] = Estimate(point[:, i], low[:, i], high[:, i])
    return out
