"""Small pure statistics over batches of score arrays, and rliable's stratified bootstrap,
evaluated for all resamples at once and reproducible.

Shapes follow rliable: a score array is ``(num_runs, num_tasks, ...)``; a run is one seed, a
task one (environment, training perturbation). Every statistic here takes a *batch* of them,
``(batch, runs, tasks, ...)``, and returns ``(batch, k)``-like arrays: the statistic of one
array ``s`` is ``f(s[None])[0]``. The aggregates are rliable's definitions;
``tests/analysis/test_analysis_stats.py`` checks each against rliable's and SciPy's own.

The bootstrap (:func:`interval_estimates`) is rliable's ``get_interval_estimates`` with the
percentile method, computed differently: rliable's ``StratifiedBootstrap`` draws one resample's
indices, calls the statistic on it, and repeats that 50,000 times, so a report spent nearly all
its time in Python calls. Here the same indices are drawn in bulk from the same stream and the
statistic is evaluated over a block of resamples in one call; the CI then comes from the same
percentiles of the same values. ``tests/analysis/test_analysis_stats.py`` holds the result equal to
rliable's, to the last bit, for every shape of estimate a report makes.

Reproducibility (docs/design.md): rliable's bootstrap draws its indices from NumPy's *global* RNG
(``np.random.choice``), whatever ``random_state`` says, and so does this one, in the same order.
:func:`interval_estimates` seeds the global RNG inside a save/restore block around each call,
with a seed derived from the report's seed and a label of the estimate, so an estimate does not
depend on what else was computed before it, and the caller's global RNG state is left as it was.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Hashable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

#: The interquartile mean trims this share of the scores at each end (rliable, SciPy).
IQM_TRIM = 0.25
#: Resamples evaluated in one call of a statistic: bounds a bootstrap's memory to about this
#: many copies of its scores, while leaving the per-call cost a small part of the work.
BLOCK = 2_000

FloatArray = np.ndarray
K = TypeVar("K", bound=Hashable)
#: A statistic over a batch: one ``(batch, runs, tasks, ...)`` array per sample -> ``(batch, k)``.
BatchStatistic = Callable[..., FloatArray]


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


def pooled_iqm(scores: FloatArray) -> FloatArray:
    """IQM over all runs and tasks of each array (rliable's ``aggregate_iqm``).
    ``(batch, runs, tasks) -> (batch,)``."""
    return iqm(scores.reshape(len(scores), -1), axis=1)


def aggregate_median(scores: FloatArray) -> FloatArray:
    """Median over tasks of the per-task mean score (rliable). ``(batch, runs, tasks) ->
    (batch,)``."""
    return np.asarray(np.median(np.mean(scores, axis=1), axis=1))


def aggregate_mean(scores: FloatArray) -> FloatArray:
    """Mean over tasks of the per-task mean score (rliable). ``(batch, runs, tasks) ->
    (batch,)``."""
    return np.asarray(np.mean(np.mean(scores, axis=1), axis=1))


def optimality_gap(scores: FloatArray, gamma: float = 1.0) -> FloatArray:
    """How far scores fall short of ``gamma``, scores above it counting as ``gamma`` (rliable).
    ``(batch, runs, tasks) -> (batch,)``, normalised so that ``gamma`` is the target."""
    flat = np.minimum(scores, gamma).reshape(len(scores), -1)
    return np.asarray(gamma - np.mean(flat, axis=1))


def improvement_probabilities(x: FloatArray, y: FloatArray) -> FloatArray:
    """P(X > Y) per task, ties counting one half: the Mann-Whitney U statistic of the runs of
    ``x`` against those of ``y`` over ``n_x n_y`` (rliable's ``probability_of_improvement``
    before its mean over tasks).

    Args:
        x: ``(batch, runs_x, tasks)``.
        y: ``(batch, runs_y, tasks)``, the same tasks.

    Returns:
        ``(batch, tasks)``.
    """
    greater = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    ties = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return np.asarray(greater + 0.5 * ties)


def score_profile(scores: FloatArray, taus: FloatArray) -> FloatArray:
    """The fraction of all runs' scores above each threshold (rliable's score distribution).

    Args:
        scores: ``(batch, runs, tasks)``.
        taus: ``(k,)`` thresholds.

    Returns:
        ``(batch, k)``.
    """
    flat = scores.reshape(len(scores), -1, 1)
    return np.asarray((flat > taus.reshape(1, 1, -1)).mean(axis=1))


def _draw_indices(shapes: Sequence[tuple[int, ...]], count: int) -> list[np.ndarray]:
    """The run indices of ``count`` resamples of arrays of ``shapes``, drawn from NumPy's global
    RNG exactly as ``count`` rounds of rliable's ``update_indices`` draw them: per resample, one
    ``np.random.choice(runs, shape)`` per array in turn. Returns one ``(count, *shape)`` array
    per shape."""
    if len({shape[0] for shape in shapes}) == 1:
        # One range for every draw: the stream of ``count`` rounds is one bulk draw, split.
        sizes = [int(np.prod(shape)) for shape in shapes]
        flat = np.random.choice(shapes[0][0], (count, sum(sizes)), replace=True)  # noqa: NPY002
        bounds = np.cumsum([0, *sizes])
        return [
            flat[:, lo:hi].reshape(count, *shape)
            for lo, hi, shape in zip(bounds[:-1], bounds[1:], shapes, strict=True)
        ]
    # Different ranges interleave per resample: draw round by round, as rliable does.
    rounds = [
        [np.random.choice(shape[0], shape, replace=True) for shape in shapes]  # noqa: NPY002
        for _ in range(count)
    ]
    return [np.stack([r[i] for r in rounds]) for i in range(len(shapes))]


def _resample(values: FloatArray, indices: FloatArray) -> FloatArray:
    """``values[indices[b, i, j, ...], j, ...]`` for each resample ``b``: the runs of each task
    (and trailing index) replaced by the drawn ones. ``(runs, ...) -> (count, runs, ...)``."""
    return np.take_along_axis(values[None], indices, axis=1)


def interval_estimates(
    scores: FloatArray | tuple[FloatArray, ...],
    func: BatchStatistic,
    *,
    reps: int,
    seed: int,
    label: str,
    confidence: float = 0.95,
) -> Estimate:
    """``func`` of the scores with a percentile stratified-bootstrap CI, seeded by
    ``(seed, label)``: rliable's ``get_interval_estimates`` (percentile method, runs resampled
    within each task), the same resamples and the same numbers, with ``func`` evaluated for
    :data:`BLOCK` resamples per call (see the module docstring).

    Args:
        scores: one ``(runs, tasks, ...)`` array, resampled over runs within each task
            (and each trailing index); or a tuple of such arrays with the same tasks, each
            resampled independently (for a comparison of two algorithms).
        func: maps a batch of the scores (the tuple as separate arguments), each
            ``(batch, runs, tasks, ...)``, to ``(batch, k)``.
        reps: bootstrap resamples.
        seed: the report's seed.
        label: names the estimate; equal labels get equal resamples.
        confidence: the CI's coverage.
    """
    arrays = scores if isinstance(scores, tuple) else (scores,)
    point = np.asarray(func(*(a[None] for a in arrays)), dtype=np.float64).reshape(-1)
    results = np.empty((reps, point.size))
    with global_rng_seeded(derive_seed(seed, label)):
        for start in range(0, reps, BLOCK):
            count = min(BLOCK, reps - start)
            indices = _draw_indices([a.shape for a in arrays], count)
            resampled = [_resample(a, i) for a, i in zip(arrays, indices, strict=True)]
            results[start : start + count] = np.asarray(func(*resampled)).reshape(count, -1)
    # arch's percentile interval, as rliable calls it: these percentiles of each column.
    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(results, [100 * alpha, 100 * (1.0 - alpha)], axis=0)
    return Estimate(point, np.asarray(low), np.asarray(high))


def grouped_estimates(
    columns: Mapping[K, FloatArray],
    statistics: BatchStatistic,
    *,
    reps: int,
    seed: int,
    label: str,
    confidence: float = 0.95,
) -> dict[K, Estimate]:
    """Per-column statistics with CIs, in one :func:`interval_estimates` call per group of
    columns of equal shape.

    The runs of each task (column) are resampled independently, so a column's CI has the
    same distribution as from a call of its own; grouping saves work per call.

    Args:
        columns: per key, one task's runs: ``(runs,)`` or ``(runs, points)``.
        statistics: ``(batch, runs, columns, ...) -> (batch, m, columns, ...)``: ``m``
            statistics per column.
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
        shape = statistics(stacked[None]).shape[1:]
        est = interval_estimates(
            stacked,
            lambda s: statistics(s).reshape(len(s), -1),
            reps=reps,
            seed=seed,
            label=label + "|".join(map(str, keys)),
            confidence=confidence,
        )
        point, low, high = (a.reshape(shape) for a in (est.point, est.low, est.high))
        for i, key in enumerate(keys):
            out[key] = Estimate(point[:, i], low[:, i], high[:, i])
    return out
