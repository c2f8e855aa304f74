"""PPO's loss terms as small pure functions (tested against hand computations)."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class SurrogateTerms(NamedTuple):
    """The clipped surrogate loss (to minimise) and its diagnostics, all scalars."""

    loss: Tensor
    approx_kl: Tensor
    clip_fraction: Tensor


def clipped_surrogate(
    log_probs: Tensor, old_log_probs: Tensor, advantages: Tensor, clip_eps: float
) -> SurrogateTerms:
    """PPO-Clip (Schulman et al. 2017, eq. 7), negated so that it is minimised.

    Args:
        log_probs: ``(B,)`` log pi_theta(a|s) under the current parameters.
        old_log_probs: ``(B,)`` log pi_old(a|s) recorded at rollout time.
        advantages: ``(B,)``.

    ``approx_kl`` is the low-variance estimator ``E[(r - 1) - log r]`` of KL(old || new)
    (Schulman, "Approximating KL divergence", 2020), which is never negative.
    """
    log_ratio = log_probs - old_log_probs
    ratio = log_ratio.exp()
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * advantages
    loss = -torch.min(unclipped, clipped).mean()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > clip_eps).float().mean()
    return SurrogateTerms(loss, approx_kl, clip_fraction)


def normalise_advantages(advantages: Tensor) -> Tensor:
    """Zero mean, unit std over the minibatch ``(B,)``; a batch of one is only centred."""
    if advantages.numel() < 2:
        return advantages - advantages.mean()
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def explained_variance(predicted: Tensor, targets: Tensor) -> float:
    """``1 - Var[y - y_hat] / Var[y]`` over ``(B,)`` tensors; NaN when the targets are constant."""
    var_y = targets.var()
    if var_y.item() == 0:
        return float("nan")
    return float(1.0 - (targets - predicted).var() / var_y)
