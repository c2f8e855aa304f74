"""The statistics against rliable's and SciPy's own, the bootstrap against rliable's to the
last bit, and its reproducibility."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import scipy.stats
from rliable import library as rly
from rliable import metrics

from gppo.analysis import stats


@pytest.fixture
def scores() -> np.ndarray:
    """``(runs, tasks)`` = (5, 3), with a tie and an outlier."""
    rng = np.random.default_rng(7)
    out = rng.normal(100.0, 20.0, size=(5, 3))
    out[0, 0] = out[1, 0]
    out[4, 2] = 1000.0
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 11])
def test_iqm_is_scipys_trimmed_mean(n: int) -> None:
    values = np.random.default_rng(n).normal(size=(n, 4))
    np.testing.assert_allclose(stats.iqm(values), scipy.stats.trim_mean(values, 0.25, axis=None))
    np.testing.assert_allclose(stats.iqm(values, 0), scipy.stats.trim_mean(values, 0.25, axis=0))


def test_aggregates_are_rliables(scores: np.ndarray) -> None:
    """Each aggregate of a batch is rliable's of each array in it."""
    batch = np.stack([scores, scores[::-1] * 1.5, scores + 40.0])
    for s, iqm, mean, median, gap in zip(
        batch,
        stats.pooled_iqm(batch),
        stats.aggregate_mean(batch),
        stats.aggregate_median(batch),
        stats.optimality_gap(batch / 200.0),
        strict=True,
    ):
        assert iqm == pytest.approx(metrics.aggregate_iqm(s), rel=1e-12)
        assert mean == pytest.approx(metrics.aggregate_mean(s), rel=1e-12)
        assert median == pytest.approx(metrics.aggregate_median(s), rel=1e-12)
        assert gap == pytest.approx(metrics.aggregate_optimality_gap(s / 200.0), rel=1e-12)


@pytest.mark.parametrize("shift", [0.0, 5.0, -30.0])
def test_probability_of_improvement_is_rliables(scores: np.ndarray, shift: float) -> None:
    other = scores[:4] + shift
    other[0, 1] = scores[2, 1]  # a tie across algorithms
    ours = stats.improvement_probabilities(scores[None], other[None])[0]
    assert ours.shape == (3,)
    np.testing.assert_allclose(ours.mean(), metrics.probability_of_improvement(scores, other))
    np.testing.assert_allclose(stats.improvement_probabilities(scores[None], scores[None]), 0.5)


def test_score_profile_is_rliables(scores: np.ndarray) -> None:
    taus = np.linspace(50, 150, 11)
    np.testing.assert_allclose(
        stats.score_profile(scores[None], taus)[0], rly.score_distributions(scores, taus)
    )


def test_iqm_ci_matches_an_independent_stratified_bootstrap(scores: np.ndarray) -> None:
    """IQM and 95% CI from rliable (through our wrapper) against SciPy's trimmed mean and a
    plain stratified bootstrap written here: each task's runs resampled with replacement."""
    reps = 20_000
    ours = stats.interval_estimates(
        scores, lambda s: stats.pooled_iqm(s)[:, None], reps=reps, seed=3, label="check"
    )
    assert ours.point[0] == pytest.approx(scipy.stats.trim_mean(scores, 0.25, axis=None))
    rng = np.random.default_rng(12345)
    n, tasks = scores.shape
    picks = rng.integers(0, n, size=(reps, n, tasks))
    resamples = scores[picks, np.arange(tasks)]  # (reps, runs, tasks)
    boot = scipy.stats.trim_mean(resamples.reshape(reps, -1), 0.25, axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    width = high - low
    assert ours.low[0] == pytest.approx(low, abs=0.03 * width)
    assert ours.high[0] == pytest.approx(high, abs=0.03 * width)


def test_the_seed_decides_rliables_resamples(scores: np.ndarray) -> None:
    """Contract with rliable 1.2: its resamples come from NumPy's global RNG, which the wrapper
    seeds; replaying ``np.random.choice`` under the same seed gives the very same CI."""
    reps = 500
    ours = stats.interval_estimates(
        scores, lambda s: stats.pooled_iqm(s)[:, None], reps=reps, seed=11, label="iqm"
    )
    n, tasks = scores.shape
    with stats.global_rng_seeded(stats.derive_seed(11, "iqm")):
        boot = [
            stats.iqm(scores[np.random.choice(n, scores.shape), np.arange(tasks)])  # noqa: NPY002
            for _ in range(reps)
        ]
    np.testing.assert_allclose([ours.low[0], ours.high[0]], np.percentile(boot, [2.5, 97.5]))


def test_estimates_are_reproducible_and_leave_the_global_rng_alone(scores: np.ndarray) -> None:
    def run(label: str, seed: int = 0) -> stats.Estimate:
        return stats.interval_estimates(
            scores, lambda s: stats.iqm(s, 1), reps=300, seed=seed, label=label
        )

    np.random.seed(99)  # noqa: NPY002
    before = np.random.random()  # noqa: NPY002
    np.random.seed(99)  # noqa: NPY002
    first = run("a")
    assert np.random.random() == before  # noqa: NPY002
    again = run("a")
    np.testing.assert_array_equal(first.low, again.low)
    np.testing.assert_array_equal(first.high, again.high)
    assert not np.array_equal(first.low, run("b").low)
    assert not np.array_equal(first.low, run("a", seed=1).low)


def _poi_bootstrap(
    x: np.ndarray, y: np.ndarray, reps: int, *, resample_x: bool, resample_y: bool
) -> np.ndarray:
    """A plain stratified bootstrap of the per-task probability of improvement, written here:
    each algorithm's runs resampled with replacement within each task, independently of the
    other's. Returns the 95% percentile CI as ``(2, tasks)``."""
    rng = np.random.default_rng(2024)
    tasks = np.arange(x.shape[1])
    boot = []
    for _ in range(reps):
        a = x[rng.integers(0, len(x), x.shape), tasks] if resample_x else x
        b = y[rng.integers(0, len(y), y.shape), tasks] if resample_y else y
        boot.append(stats.improvement_probabilities(a[None], b[None])[0])
    return np.percentile(np.asarray(boot), [2.5, 97.5], axis=0)


def test_two_algorithms_are_resampled_independently() -> None:
    """The CI of a comparison equals a hand-written bootstrap that resamples both algorithms'
    runs independently; resampling neither (a zero-width CI), or only one of them (a narrower
    CI), does not."""
    rng = np.random.default_rng(21)
    x = rng.normal(0.0, 1.0, size=(10, 3))
    y = rng.normal(0.3, 1.0, size=(8, 3))  # fewer runs than x, overlapping scores
    reps = 4000
    est = stats.interval_estimates(
        (x, y),
        lambda a, b: stats.improvement_probabilities(a, b),
        reps=reps,
        seed=0,
        label="poi",
    )
    np.testing.assert_allclose(est.point, stats.improvement_probabilities(x[None], y[None])[0])
    assert np.all(est.low <= est.point)
    assert np.all(est.point <= est.high)
    assert np.all(est.high - est.low > 0.2), "no spread: the runs were not resampled"

    both = _poi_bootstrap(x, y, reps, resample_x=True, resample_y=True)
    np.testing.assert_allclose(est.low, both[0], atol=0.03)
    np.testing.assert_allclose(est.high, both[1], atol=0.03)
    width = float(np.mean(est.high - est.low))
    assert width == pytest.approx(float(np.mean(both[1] - both[0])), abs=0.03)
    # The tolerance tells the alternatives apart: resampling one algorithm only is narrower.
    for only_x in (True, False):
        one = _poi_bootstrap(x, y, reps, resample_x=only_x, resample_y=not only_x)
        assert width - float(np.mean(one[1] - one[0])) > 0.08, (only_x, width, one)


def _rliables(
    scores: np.ndarray | tuple[np.ndarray, ...],
    func: Callable[..., np.ndarray],
    reps: int,
    label: str,
) -> tuple[np.ndarray, np.ndarray]:
    """rliable's own ``get_interval_estimates`` under the seed :func:`stats.interval_estimates`
    gives ``label`` (seed 5): the point and the ``(2, k)`` interval."""
    data = {"x": list(scores) if isinstance(scores, tuple) else scores}
    with stats.global_rng_seeded(stats.derive_seed(5, label)):
        points, intervals = rly.get_interval_estimates(
            data, func, reps=reps, confidence_interval_size=0.95
        )
    return np.asarray(points["x"]).reshape(-1), np.asarray(intervals["x"]).reshape(2, -1)


def _unbatched(func: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """The statistic of one sample, as rliable calls it, from a batched one."""
    return lambda *arrays: func(*(a[None] for a in arrays))[0]


def _aggregates(s: np.ndarray) -> np.ndarray:
    return np.concatenate(
        [
            np.stack(
                [
                    stats.aggregate_median(s),
                    stats.pooled_iqm(s),
                    stats.aggregate_mean(s),
                    stats.optimality_gap(s / 200.0),
                ],
                axis=1,
            ),
            stats.score_profile(s / 200.0, np.linspace(0.0, 1.0, 11)),
        ],
        axis=1,
    )


_RNG = np.random.default_rng(3)
#: Every shape of estimate a report makes: the aggregates and profile of one algorithm over
#: tasks (ties and one run), per-cell statistics of a group of columns, a learning curve's
#: (runs, tasks, points), a comparison of two algorithms with equal and with unequal run counts
#: (the last draws its indices round by round), and more resamples than one block.
_CASES = {
    "aggregates": (_RNG.integers(0, 200, (5, 4)).astype(float), _aggregates, 3_000),
    "one run": (_RNG.normal(100.0, 9.0, (1, 3)), _aggregates, 500),
    "cells": (
        _RNG.normal(500.0, 200.0, (3, 7)),
        lambda s: np.stack([stats.iqm(s, 1), s.mean(axis=1), np.median(s, axis=1)], 1).reshape(
            len(s), -1
        ),
        2_500,
    ),
    "curve": (_RNG.normal(size=(4, 2, 12)), lambda s: stats.iqm(s, 1).reshape(len(s), -1), 800),
    "equal runs": (
        (_RNG.normal(size=(5, 3)), _RNG.normal(0.2, 1.0, (5, 3))),
        stats.improvement_probabilities,
        2_000,
    ),
    "unequal runs": (
        (_RNG.normal(size=(5, 3)), _RNG.normal(0.2, 1.0, (3, 3))),
        stats.improvement_probabilities,
        700,
    ),
}


@pytest.mark.parametrize("case", list(_CASES))
def test_the_bootstrap_is_rliables_to_the_last_bit(case: str) -> None:
    """Same resamples, same statistic values, same percentiles: point and interval equal
    rliable's own ``get_interval_estimates`` exactly, not within a tolerance."""
    scores, func, reps = _CASES[case]
    ours = stats.interval_estimates(scores, func, reps=reps, seed=5, label=case)
    point, interval = _rliables(scores, _unbatched(func), reps, case)
    np.testing.assert_array_equal(ours.point, point)
    np.testing.assert_array_equal(ours.low, interval[0])
    np.testing.assert_array_equal(ours.high, interval[1])
    assert np.any(ours.high > ours.low) or case == "one run"  # resamples that differ


def test_blocks_of_resamples_do_not_change_the_estimate(monkeypatch: pytest.MonkeyPatch) -> None:
    """The block size is how many resamples one call evaluates, not which: any split gives the
    same interval."""
    scores, func, reps = _CASES["aggregates"]
    whole = stats.interval_estimates(scores, func, reps=reps, seed=5, label="blocks")
    monkeypatch.setattr(stats, "BLOCK", 7)
    split = stats.interval_estimates(scores, func, reps=reps, seed=5, label="blocks")
    np.testing.assert_array_equal(whole.low, split.low)
    np.testing.assert_array_equal(whole.high, split.high)
