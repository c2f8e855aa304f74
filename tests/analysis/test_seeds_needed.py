"""How many seeds a comparison needs, on hand-built scores whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from gppo.analysis.seeds_needed import (
    SEED_COUNTS,
    seeds_to_separate,
    separation_probability,
)

#: Five runs on one task, evenly spread: an IQM interval of about +-1.5 at five seeds.
BASE = np.array([[0.0], [1.0], [2.0], [3.0], [4.0]])


def test_well_separated_scores_need_the_fewest_seeds() -> None:
    answer = seeds_to_separate(BASE + 100.0, BASE)
    assert answer.seeds == SEED_COUNTS[0]
    assert answer.separation[SEED_COUNTS[0]] == 1.0


@pytest.mark.parametrize("scores", [BASE, np.full((3, 1), 1000.0)], ids=["spread", "constant"])
def test_identical_distributions_never_separate(scores: np.ndarray) -> None:
    answer = seeds_to_separate(scores, scores.copy())
    assert answer.seeds is None
    # 95% intervals of the same distribution overlap in almost every simulated study.
    assert answer.separation[SEED_COUNTS[-1]] < 0.05


def test_a_smaller_difference_needs_more_seeds() -> None:
    needed = [seeds_to_separate(BASE + shift, BASE).seeds for shift in (1.5, 3.0, 6.0)]
    assert None not in needed
    assert needed[0] > needed[1] > needed[2] == SEED_COUNTS[0]
    # A shift of half the runs' spacing is told apart only by a large study, if at all.
    small = seeds_to_separate(BASE + 0.5, BASE).seeds
    assert small is None or small >= 50


def test_the_separation_grows_with_the_seed_count() -> None:
    shares = [separation_probability(BASE + 2.0, BASE, n) for n in (5, 10, 30, 100)]
    assert shares == sorted(shares)
    assert shares[0] < 0.5
    assert shares[-1] > 0.95


def test_constant_scores_that_differ_separate_at_once() -> None:
    assert seeds_to_separate(np.full((3, 1), 1000.0), np.full((3, 1), 900.0)).seeds == 3


def test_the_answer_is_reproducible_and_does_not_depend_on_the_search() -> None:
    a, b = BASE + 1.0, BASE
    first, again = seeds_to_separate(a, b), seeds_to_separate(a, b)
    assert first == again
    for n, share in first.separation.items():
        assert separation_probability(a, b, n) == share
    assert seeds_to_separate(a, b, seed=1) != first


def test_tasks_are_resampled_apart() -> None:
    """Two tasks, the algorithms apart on both: as well separated as on one."""
    two = np.hstack([BASE, BASE * 10])
    assert seeds_to_separate(two + 1000.0, two).seeds == SEED_COUNTS[0]


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="same tasks"):
        separation_probability(np.zeros((3, 2)), np.zeros((3, 1)), 5)
    with pytest.raises(ValueError, match="at least one run"):
        separation_probability(np.zeros((0, 1)), np.zeros((3, 1)), 5)
