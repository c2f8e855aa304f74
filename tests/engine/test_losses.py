"""PPO's loss terms and the Gaussian helpers, against hand computations and torch.distributions."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal

from gppo.algorithms.losses import clipped_surrogate, explained_variance, normalise_advantages
from gppo.models.mlp import gaussian_entropy, gaussian_log_prob

EPS = 0.2

# Five samples, one per case: (ratio, advantage)
#   0: ratio 1.5 > 1 + eps, A > 0  -> clipped to 1.2 * A      (no gradient)
#   1: ratio 0.5 < 1 - eps, A < 0  -> clipped to 0.8 * A      (no gradient)
#   2: ratio 1.5 > 1 + eps, A < 0  -> NOT clipped: min picks 1.5 * A (pessimistic)
#   3: ratio 0.5 < 1 - eps, A > 0  -> NOT clipped: min picks 0.5 * A
#   4: ratio 1.1 inside the range  -> 1.1 * A
RATIOS = [1.5, 0.5, 1.5, 0.5, 1.1]
ADVANTAGES = [2.0, -1.0, -1.0, 2.0, 1.0]


def _surrogate_inputs() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    old = torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0], dtype=torch.float64)
    new = (old + torch.log(torch.tensor(RATIOS, dtype=torch.float64))).requires_grad_(True)
    return new, old, torch.tensor(ADVANTAGES, dtype=torch.float64)


def test_ratio_one_gives_minus_mean_advantage() -> None:
    """When nothing changed, the loss is -mean(A) and KL and clip fraction are zero."""
    logp = torch.tensor([-1.0, -2.0, 0.3])
    adv = torch.tensor([1.0, -3.0, 0.5])
    terms = clipped_surrogate(logp, logp.clone(), adv, EPS)
    assert terms.loss.item() == pytest.approx(-(1.0 - 3.0 + 0.5) / 3)
    assert terms.approx_kl.item() == 0.0
    assert terms.clip_fraction.item() == 0.0


def test_loss_value_by_hand() -> None:
    """Sum of min terms: 2.4 - 0.8 - 1.5 + 1.0 + 1.1 = 2.2, so the loss is -2.2 / 5."""
    new, old, adv = _surrogate_inputs()
    terms = clipped_surrogate(new, old, adv, EPS)
    assert terms.loss.item() == pytest.approx(-0.44, rel=1e-9)


def test_gradient_is_zero_exactly_where_clipped() -> None:
    """d loss / d log_prob = -ratio * A / B where the unclipped term is chosen, else 0."""
    new, old, adv = _surrogate_inputs()
    clipped_surrogate(new, old, adv, EPS).loss.backward()
    assert new.grad is not None
    expected = [0.0, 0.0, -1.5 * -1.0 / 5, -0.5 * 2.0 / 5, -1.1 * 1.0 / 5]
    torch.testing.assert_close(new.grad, torch.tensor(expected, dtype=torch.float64))


def test_negative_advantage_above_range_is_not_clipped() -> None:
    """The pessimistic min keeps the unclipped term for A < 0 and ratio > 1 + eps."""
    old = torch.zeros(1)
    new = torch.log(torch.tensor([2.0]))
    terms = clipped_surrogate(new, old, torch.tensor([-1.0]), EPS)
    assert terms.loss.item() == pytest.approx(2.0)  # -(2 * -1), not -(1.2 * -1)


def test_clip_fraction_counts_samples_outside_the_range() -> None:
    """Four of the five ratios are outside [0.8, 1.2]."""
    new, old, adv = _surrogate_inputs()
    assert clipped_surrogate(new, old, adv, EPS).clip_fraction.item() == pytest.approx(0.8)


def test_approx_kl_by_hand_and_never_negative() -> None:
    """approx_kl = mean((r - 1) - log r): by hand for the fixed ratios, >= 0 for random ones."""
    new, old, adv = _surrogate_inputs()
    by_hand = sum((r - 1) - math.log(r) for r in RATIOS) / len(RATIOS)
    assert clipped_surrogate(new, old, adv, EPS).approx_kl.item() == pytest.approx(by_hand)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        a, b = torch.randn(64, generator=gen), torch.randn(64, generator=gen)
        assert clipped_surrogate(a, b, torch.randn(64, generator=gen), EPS).approx_kl.item() >= 0


def test_normalise_advantages() -> None:
    """Zero mean, unit (sample) std; a single advantage is only centred, to 0."""
    adv = torch.tensor([1.0, 2.0, 3.0, 10.0])
    out = normalise_advantages(adv)
    assert out.mean().item() == pytest.approx(0.0, abs=1e-6)
    assert out.std().item() == pytest.approx(1.0, rel=1e-5)
    assert normalise_advantages(torch.tensor([5.0])).tolist() == [0.0]


def test_explained_variance() -> None:
    """Perfect prediction 1, predicting the mean 0, a worse-than-mean guess negative."""
    y = torch.tensor([1.0, 2.0, 4.0, 8.0])
    assert explained_variance(y.clone(), y) == pytest.approx(1.0)
    assert explained_variance(torch.full_like(y, y.mean().item()), y) == pytest.approx(0.0)
    assert explained_variance(-y, y) < 0


def test_explained_variance_constant_targets_is_nan() -> None:
    """Constant targets have no variance to explain: NaN."""
    assert math.isnan(explained_variance(torch.tensor([1.0, 2.0]), torch.tensor([3.0, 3.0])))


def test_explained_variance_single_target_is_nan_without_warning() -> None:
    """One target is a constant one: NaN, and no torch 'degrees of freedom' warning.

    PPO calls this on the whole rollout, which holds one sample when a step budget leaves one
    step for the last rollout of a single env; under warnings-as-errors that run would crash.
    """
    assert math.isnan(explained_variance(torch.tensor([1.0]), torch.tensor([2.0])))


@pytest.mark.parametrize("per_sample_std", [False, True])
def test_gaussian_log_prob_matches_torch_normal(per_sample_std: bool) -> None:
    """Summed diagonal log-density equals ``Normal(mean, std).log_prob(a).sum(-1)``."""
    gen = torch.Generator().manual_seed(1)
    mean = torch.randn(7, 3, generator=gen, dtype=torch.float64)
    actions = torch.randn(7, 3, generator=gen, dtype=torch.float64)
    shape = (7, 3) if per_sample_std else (3,)
    log_std = 0.5 * torch.randn(shape, generator=gen, dtype=torch.float64)
    expected = Normal(mean, log_std.exp()).log_prob(actions).sum(-1)
    got = gaussian_log_prob(actions, mean, log_std)
    assert got.shape == (7,)
    torch.testing.assert_close(got, expected)


def test_gaussian_entropy_matches_torch_normal() -> None:
    """Summed entropy equals ``Normal(0, std).entropy().sum()``."""
    log_std = torch.tensor([-1.0, 0.0, 0.7], dtype=torch.float64)
    expected = Normal(torch.zeros(3, dtype=torch.float64), log_std.exp()).entropy().sum()
    torch.testing.assert_close(gaussian_entropy(log_std), expected)
