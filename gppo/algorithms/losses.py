"""PPO's loss terms as small pure functions (tested against hand computations)."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from gppo.algorithms.buffers import Minibatch
from gppo.models.backprop import mlp_backward, mlp_forward
from gppo.models.mlp import GaussianPolicy, ValueNet, gaussian_log_prob

_LOG_2PI = math.log(2.0 * math.pi)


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
    """``1 - Var[y - y_hat] / Var[y]`` over ``(B,)`` tensors; NaN when the targets are constant
    or there are fewer than two of them."""
    if targets.numel() < 2:
        return float("nan")
    var_y = targets.var()
    if var_y.item() == 0:
        return float("nan")
    return float(1.0 - (targets - predicted).var() / var_y)


class PolicyTerms(NamedTuple):
    """PPO's clipped surrogate on one minibatch and its diagnostics (scalar tensors)."""

    policy_loss: Tensor
    approx_kl: Tensor
    clip_fraction: Tensor


class PPOTerms(NamedTuple):
    """PPO's loss on one minibatch and its diagnostics (scalar tensors)."""

    policy_loss: Tensor
    value_loss: Tensor
    approx_kl: Tensor
    clip_fraction: Tensor


def gaussian_policy_log_probs(policy: GaussianPolicy, obs: Tensor, actions: Tensor) -> Tensor:
    """``log pi(actions | obs)`` under the current parameters, without autograd: ``(B,)``.

    Args:
        obs: ``(B, obs_dim)`` normalised observations; actions: ``(B, act_dim)``.
    """
    with torch.no_grad():
        return gaussian_log_prob(actions, mlp_forward(policy.mean_net, obs)[0], policy.log_std)


@torch.no_grad()
def policy_terms_and_grads(
    policy: GaussianPolicy,
    batch: Minibatch,
    clip_eps: float,
    ent_coef: float,
    kl_limit: float | None,
) -> PolicyTerms | None:
    """The clipped surrogate minus ``ent_coef * H`` and its exact gradient, by hand.

    The same loss as :func:`clipped_surrogate` plus the Gaussian entropy bonus; the gradients
    are written into the policy parameters' ``.grad`` (``tests/engine/test_backprop.py`` checks them
    against autograd). With ``log p = -0.5 * sum(z^2) - sum(log_std) - const`` and
    ``z = (a - mu) / std``: ``d log p / d mu = z / std`` and ``d log p / d log_std = z^2 - 1``.
    The clipped term passes gradient ``-r * A / B`` to ``log p`` exactly where the unclipped
    term is the minimum.

    Returns ``None``, before touching any gradient, when ``kl_limit`` is given and the
    minibatch's approximate KL exceeds it (SB3's early stopping).
    """
    n = batch.obs.shape[0]
    mean, pol_saved = mlp_forward(policy.mean_net, batch.obs)
    inv_std = torch.exp(-policy.log_std)
    z = (batch.actions - mean) * inv_std
    log_probs = -0.5 * z.square().sum(-1) - policy.log_std.sum() - 0.5 * _LOG_2PI * z.shape[-1]
    log_ratio = log_probs - batch.log_probs
    ratio = log_ratio.exp()
    approx_kl = ((ratio - 1.0) - log_ratio).mean()
    if kl_limit is not None and approx_kl.item() > kl_limit:
        return None
    unclipped = ratio * batch.advantages
    clipped = ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * batch.advantages
    policy_loss = -torch.minimum(unclipped, clipped).mean()
    d_logp = torch.where(unclipped <= clipped, unclipped, 0.0).mul_(-1.0 / n)  # (B,)
    mlp_backward(policy.mean_net, pol_saved, d_logp.unsqueeze(-1) * z * inv_std)
    assert policy.log_std.grad is not None
    # d/d log_std of sum_i d_logp_i * log p_i, minus ent_coef * dH/dlog_std (= 1 per dim).
    torch.sum(d_logp.unsqueeze(-1) * (z.square() - 1.0), dim=0, out=policy.log_std.grad)
    policy.log_std.grad.sub_(ent_coef)
    clip_fraction = ((ratio - 1.0).abs() > clip_eps).float().mean()
    return PolicyTerms(policy_loss, approx_kl, clip_fraction)


@torch.no_grad()
def value_loss_and_grads(value: ValueNet, obs: Tensor, targets: Tensor, vf_coef: float) -> Tensor:
    """``0.5 * mean((V(obs) - targets)^2)`` (returned) and the gradient of ``vf_coef`` times it,
    written into the value network's ``.grad``. ``obs: (B, obs_dim)``, ``targets: (B,)``."""
    v, saved = mlp_forward(value.net, obs)
    v_err = v.squeeze(-1) - targets
    loss = 0.5 * v_err.square().mean()
    mlp_backward(value.net, saved, v_err.mul_(vf_coef / obs.shape[0]).unsqueeze(-1))
    return loss


def ppo_terms_and_grads(
    policy: GaussianPolicy,
    value: ValueNet,
    batch: Minibatch,
    clip_eps: float,
    vf_coef: float,
    ent_coef: float,
    kl_limit: float | None,
) -> PPOTerms | None:
    """PPO's joint loss ``L = L_clip + vf_coef * L_vf - ent_coef * H`` and its exact gradient:
    :func:`policy_terms_and_grads` then :func:`value_loss_and_grads` on ``batch.returns``.

    Returns ``None``, before touching any gradient, when the minibatch's approximate KL exceeds
    ``kl_limit``.
    """
    terms = policy_terms_and_grads(policy, batch, clip_eps, ent_coef, kl_limit)
    if terms is None:
        return None
    value_loss = value_loss_and_grads(value, batch.obs, batch.returns, vf_coef)
    return PPOTerms(terms.policy_loss, value_loss, terms.approx_kl, terms.clip_fraction)
