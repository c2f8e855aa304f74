"""GAE against hand computations (gamma = 0.9, lambda = 0.8, so gamma * lambda = 0.72).

Every expected number below was worked out by hand from
``delta_t = r_t + gamma (1 - term_t) V(s_{t+1}) - V(s_t)`` and
``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``; the arithmetic is in the comments.
"""

from __future__ import annotations

import numpy as np
import pytest

from gppo.algorithms.returns import gae

GAMMA, LAM = 0.9, 0.8


def col(*xs: float) -> np.ndarray:
    """A ``(T, 1)`` float32 column: one env."""
    return np.array(xs, dtype=np.float32)[:, None]


def flags(*xs: int) -> np.ndarray:
    """A ``(T, 1)`` bool column."""
    return np.array(xs, dtype=bool)[:, None]


# A three-step episode fragment whose next_values are consistent (next_values[t] = values[t+1]).
REWARDS = col(1.0, 2.0, 3.0)
VALUES = col(0.5, 1.0, 1.5)
NEXT_VALUES = col(1.0, 1.5, 2.0)
NO = flags(0, 0, 0)


def test_no_done_matches_hand_computation() -> None:
    """No episode boundary: the recursion runs through and the last step bootstraps."""
    adv, ret = gae(REWARDS, VALUES, NEXT_VALUES, NO, NO, GAMMA, LAM)
    # deltas: 1 + .9*1 - .5 = 1.4; 2 + .9*1.5 - 1 = 2.35; 3 + .9*2 - 1.5 = 3.3
    # A2 = 3.3; A1 = 2.35 + .72*3.3 = 4.726; A0 = 1.4 + .72*4.726 = 4.80272
    np.testing.assert_allclose(adv[:, 0], [4.80272, 4.726, 3.3], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [5.30272, 5.726, 4.8], rtol=1e-6)
    assert adv.shape == ret.shape == (3, 1)
    assert adv.dtype == ret.dtype == np.float32


# A four-step fragment with an episode end after step 1.
REWARDS4 = col(1.0, 1.0, 1.0, 1.0)
VALUES4 = col(0.5, 0.4, 0.3, 0.2)


def test_termination_mid_rollout_cuts_bootstrap_and_recursion() -> None:
    """A terminal step ignores its next value and does not see the next episode's advantages."""
    next_values = col(0.4, 99.0, 0.2, 0.6)  # 99 must be ignored: step 1 is terminal
    ended = flags(0, 1, 0, 0)
    adv, ret = gae(REWARDS4, VALUES4, next_values, ended, ended, GAMMA, LAM)
    # deltas: 1 + .9*.4 - .5 = .86; 1 - .4 = .6; 1 + .9*.2 - .3 = .88; 1 + .9*.6 - .2 = 1.34
    # A3 = 1.34; A2 = .88 + .72*1.34 = 1.8448; A1 = .6 (cut); A0 = .86 + .72*.6 = 1.292
    np.testing.assert_allclose(adv[:, 0], [1.292, 0.6, 1.8448, 1.34], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + VALUES4, rtol=1e-6)


def test_truncation_mid_rollout_bootstraps_but_cuts_recursion() -> None:
    """A truncated step bootstraps from the value of its true last state (here 2.0)."""
    next_values = col(0.4, 2.0, 0.2, 0.6)
    terminated = flags(0, 0, 0, 0)
    done = flags(0, 1, 0, 0)
    adv, _ = gae(REWARDS4, VALUES4, next_values, terminated, done, GAMMA, LAM)
    # delta1 = 1 + .9*2 - .4 = 2.4 (bootstrapped); A1 = 2.4 (cut); A0 = .86 + .72*2.4 = 2.588
    # A2, A3 as in the termination case: the next episode is unaffected by the boundary.
    np.testing.assert_allclose(adv[:, 0], [2.588, 2.4, 1.8448, 1.34], rtol=1e-6)


def test_end_of_rollout_bootstrap_per_env() -> None:
    """Two envs: env 0 bootstraps from next_values[-1]; env 1 terminates at the last step."""
    rewards = np.hstack([REWARDS, REWARDS])
    values = np.hstack([VALUES, VALUES])
    next_values = np.hstack([NEXT_VALUES, col(1.0, 1.5, 50.0)])  # 50 ignored (terminal)
    ended = np.hstack([NO, flags(0, 0, 1)])
    adv, _ = gae(rewards, values, next_values, ended, ended, GAMMA, LAM)
    np.testing.assert_allclose(adv[:, 0], [4.80272, 4.726, 3.3], rtol=1e-6)
    # env 1 deltas: 1.4, 2.35, 3 - 1.5 = 1.5; A1 = 2.35 + .72*1.5 = 3.43; A0 = 1.4 + .72*3.43
    np.testing.assert_allclose(adv[:, 1], [3.8696, 3.43, 1.5], rtol=1e-6)


def test_end_of_rollout_bootstrap_value_propagates() -> None:
    """Raising the final bootstrap by 1 raises A_t by gamma * (gamma * lambda)^(T-1-t)."""
    bumped = NEXT_VALUES.copy()
    bumped[-1] += 1.0
    base, _ = gae(REWARDS, VALUES, NEXT_VALUES, NO, NO, GAMMA, LAM)
    adv, _ = gae(REWARDS, VALUES, bumped, NO, NO, GAMMA, LAM)
    np.testing.assert_allclose((adv - base)[:, 0], [0.9 * 0.72**2, 0.9 * 0.72, 0.9], rtol=1e-5)


@pytest.mark.parametrize("ended_at", [None, 1])
def test_returns_are_advantages_plus_values(ended_at: int | None) -> None:
    """``returns = advantages + values`` with and without an episode boundary."""
    rng = np.random.default_rng(0)
    rewards, values, next_values = (rng.normal(size=(4, 2)).astype(np.float32) for _ in range(3))
    done = np.zeros((4, 2), dtype=bool)
    if ended_at is not None:
        done[ended_at, 0] = True
    adv, ret = gae(rewards, values, next_values, done, done, GAMMA, LAM)
    np.testing.assert_allclose(ret, adv + values, rtol=1e-6, atol=1e-6)


def test_lambda_one_is_discounted_return_minus_value() -> None:
    """lambda = 1: A_t = (bootstrapped discounted return) - V(s_t)."""
    adv, ret = gae(REWARDS, VALUES, NEXT_VALUES, NO, NO, GAMMA, 1.0)
    # G2 = 3 + .9*2 = 4.8; G1 = 2 + .9*4.8 = 6.32; G0 = 1 + .9*6.32 = 6.688
    np.testing.assert_allclose(ret[:, 0], [6.688, 6.32, 4.8], rtol=1e-6)
    np.testing.assert_allclose(adv[:, 0], [6.188, 5.32, 3.3], rtol=1e-6)


def test_lambda_zero_is_one_step_td_error() -> None:
    """lambda = 0: A_t = r_t + gamma V(s_{t+1}) - V(s_t)."""
    adv, _ = gae(REWARDS, VALUES, NEXT_VALUES, NO, NO, GAMMA, 0.0)
    np.testing.assert_allclose(adv[:, 0], [1.4, 2.35, 3.3], rtol=1e-6)
