"""The GPPO paper's statistic of training: the IQM over runs of the returns at one training
episode, with a plain 100-resample bootstrap, against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from gppo.analysis.frames import TRAINING_COLUMNS
from gppo.analysis.paper_statistic import PAPER_RESAMPLES, at_episode, common_episode
from gppo.analysis.stats import iqm


def _training(episodes: dict[tuple[str, int], list[float]]) -> pd.DataFrame:
    """One task's training rows: per (algorithm, seed) the returns of episodes 1, 2, ...,
    each of length 10 x its return's integer part."""
    rows = [
        {
            "algorithm": algorithm,
            "env": "Walker2d-v5",
            "train_perturbation": "nominal",
            "seed": seed,
            "episode": i,
            "env_steps": 100 * i,
            "return": value,
            "length": 10 * int(value),
        }
        for (algorithm, seed), values in episodes.items()
        for i, value in enumerate(values, 1)
    ]
    return pd.DataFrame(rows, columns=list(TRAINING_COLUMNS))


def _authors_iqm(values: np.ndarray) -> float:
    """The authors' definition, written out: sort, keep [floor(n/4), ceil(3n/4)), mean."""
    ordered = np.sort(values)
    n = len(ordered)
    return float(ordered[math.floor(0.25 * n) : math.ceil(0.75 * n)].mean())


@pytest.mark.parametrize("n", range(1, 13))
def test_the_iqm_is_the_authors_for_every_run_count(n: int) -> None:
    values = np.random.default_rng(n).normal(size=n)
    assert float(iqm(values)) == pytest.approx(_authors_iqm(values), rel=1e-12)


def test_three_runs_are_their_plain_mean_and_five_their_middle_three() -> None:
    three = _training({("gppo", s): [1.0, v] for s, v in enumerate([10.0, 40.0, 100.0])})
    est = at_episode(three, "gppo", 2, seed=0, label="t")
    assert est is not None
    assert est.point == pytest.approx(50.0)
    np.testing.assert_array_equal(est.returns, [10.0, 40.0, 100.0])
    np.testing.assert_array_equal(est.lengths, [100, 400, 1000])
    five = _training({("gppo", s): [v] for s, v in enumerate([5.0, 1.0, 9.0, 3.0, 7.0])})
    est5 = at_episode(five, "gppo", 1, seed=0, label="t")
    assert est5 is not None
    assert est5.point == pytest.approx(5.0)
    np.testing.assert_array_equal(est5.returns, [5.0, 1.0, 9.0, 3.0, 7.0])  # by seed


def test_the_interval_is_a_plain_bootstrap_of_the_runs() -> None:
    values = [10.0, 40.0, 100.0]
    frame = _training({("gppo", s): [v] for s, v in enumerate(values)})
    est = at_episode(frame, "gppo", 1, seed=0, label="t")
    assert est is not None
    # Every resample's IQM is the mean of three of the values: the bounds are such means.
    means = {(a + b + c) / 3 for a in values for b in values for c in values}
    assert min(means) <= est.low <= est.point <= est.high <= max(means)
    assert est.low < est.point < est.high
    same = _training({("gppo", s): [7.0] for s in range(3)})
    flat = at_episode(same, "gppo", 1, seed=0, label="t")
    assert flat is not None
    assert flat.low == flat.high == flat.point == 7.0
    assert PAPER_RESAMPLES == 100


def test_the_estimate_is_reproducible_and_seeded_by_its_label() -> None:
    frame = _training({("gppo", s): [float(v)] for s, v in enumerate([3, 8, 20, 21, 50])})
    a = at_episode(frame, "gppo", 1, seed=0, label="Walker2d-v5/gppo")
    b = at_episode(frame, "gppo", 1, seed=0, label="Walker2d-v5/gppo")
    c = at_episode(frame, "gppo", 1, seed=0, label="Humanoid-v5/gppo")
    assert a is not None
    assert b is not None
    assert c is not None
    assert (a.low, a.high) == (b.low, b.high)
    assert (a.low, a.high) != (c.low, c.high)


def test_the_common_episode_is_the_last_every_compared_run_reached() -> None:
    frame = _training(
        {
            ("gppo", 0): [1.0] * 10,
            ("gppo", 1): [1.0] * 12,
            ("ppo", 0): [1.0] * 8,
            ("ppo", 1): [1.0] * 20,
        }
    )
    assert common_episode(frame, ["gppo", "ppo"]) == 8
    assert common_episode(frame, ["gppo"]) == 10
    assert common_episode(frame, ["gppo", "ddpg"]) is None
    assert at_episode(frame, "ppo", 9, seed=0, label="t") is not None  # seed 1 reached it
    assert at_episode(frame, "gppo", 13, seed=0, label="t") is None
