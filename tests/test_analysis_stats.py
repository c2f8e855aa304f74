"""The statistics against rliable's and SciPy's own, and the bootstrap's reproducibility."""

from __future__ import annotations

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
    np.testing.assert_allclose(stats.task_iqm(values[:, :, None]), stats.iqm(values, 0))


def test_aggregates_are_rliables(scores: np.ndarray) -> None:
    np.testing.assert_allclose(stats.iqm(scores), metrics.aggregate_iqm(scores))
    np.testing.assert_allclose(stats.aggregate_mean(scores), metrics.aggregate_mean(scores))
    np.testing.assert_allclose(stats.aggregate_median(scores), metrics.aggregate_median(scores))
    normalised = scores / 200.0
    np.testing.assert_allclose(
        stats.optimality_gap(normalised), metrics.aggregate_optimality_gap(normalised)
    )


@pytest.mark.parametrize("shift", [0.0, 5.0, -30.0])
def test_probability_of_improvement_is_rliables(scores: np.ndarray, shift: float) -> None:
    other = scores[:4] + shift
    other[0, 1] = scores[2, 1]  # a tie across algorithms
    ours = stats.improvement_probabilities(scores, other)
    assert ours.shape == (3,)
    np.testing.assert_allclose(ours.mean(), metrics.probability_of_improvement(scores, other))
    np.testing.assert_allclose(stats.improvement_probabilities(scores, scores), 0.5)


def test_score_profile_is_rliables(scores: np.ndarray) -> None:
    taus = np.linspace(50, 150, 11)
    np.testing.assert_allclose(
        stats.score_profile(scores, taus), rly.score_distributions(scores, taus)
    )


def test_iqm_ci_matches_an_independent_stratified_bootstrap(scores: np.ndarray) -> None:
    """IQM and 95% CI from rliable (through our wrapper) against SciPy's trimmed mean and a
    plain stratified bootstrap written here: each task's runs resampled with replacement."""
    reps = 20_000
    ours = stats.interval_estimates(
        scores, lambda s: np.array([stats.iqm(s)]), reps=reps, seed=3, label="check"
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
        scores, lambda s: np.array([stats.iqm(s)]), reps=reps, seed=11, label="iqm"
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
            scores, lambda s: stats.iqm(s, 0), reps=300, seed=seed, label=label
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
        boot.append(stats.improvement_probabilities(a, b))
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
    np.testing.assert_allclose(est.point, stats.improvement_probabilities(x, y))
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
