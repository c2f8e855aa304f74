"""Proximal Policy Optimisation (clip variant) with GAE, read top to bottom.

Defaults follow Spinning Up's PPO: clip 0.2, GAE gamma 0.99 and
lambda 0.97, KL early stopping at target 0.01 by Spinning Up's rule (the policy stops once its
KL over the whole rollout exceeds 1.5x the target; the value function trains on), Adam 3e-4 for
the policy and 1e-3 for the value function, 64x64 MLPs. The update is minibatch SGD over several
epochs, as in most implementations (CleanRL, SB3); Spinning Up's full-batch variant is
``minibatch_size`` equal to the rollout size.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from torch import Tensor, nn

from gppo.agent import Agent
from gppo.algorithms.budget import Budget
from gppo.algorithms.buffers import Minibatch, Rollout, epoch_minibatches, flatten_rollout
from gppo.algorithms.early_stopping import KLStop, approx_kl
from gppo.algorithms.failing_stop import failing_stop
from gppo.algorithms.losses import (
    explained_variance,
    gaussian_policy_log_probs,
    normalise_advantages,
    policy_terms_and_grads,
    value_loss_and_grads,
)
from gppo.algorithms.ppo_config import PPOConfig
from gppo.algorithms.progress import ProgressCallback
from gppo.algorithms.result import TrainResult
from gppo.algorithms.rollout import EnvLoop, run_iterations
from gppo.algorithms.training_state import Checkpointing, RunParts, start_checkpointer
from gppo.algorithms.value_scale import ValueScale
from gppo.envs.make import EnvSpec
from gppo.models.backprop import mlp_forward
from gppo.models.flat import clip_grad_norm, flatten_parameters
from gppo.models.mlp import GaussianPolicy, ValueNet, gaussian_entropy


def build_modules(config: PPOConfig, obs_dim: int, act_dim: int) -> dict[str, nn.Module]:
    """The policy and value networks (call after seeding torch: initialisation is random)."""
    return {
        "policy": GaussianPolicy(
            obs_dim, act_dim, config.hidden, config.activation, config.log_std_init
        ),
        "value": ValueNet(obs_dim, config.hidden, config.activation),
    }


def update(
    config: PPOConfig,
    policy: GaussianPolicy,
    value: ValueNet,
    optimizers: dict[str, torch.optim.Optimizer],
    data: dict[str, Tensor],
    value_scale: ValueScale,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Minibatch epochs of the clipped objective with KL early stopping (``config.kl_stop``).

    Args:
        optimizers: ``policy`` and ``value``, each over its network's one flat parameter, so
            that the value function can step alone once the policy has stopped.
        data: the flattened rollout (:func:`flatten_rollout`), ``(T * N, ...)`` tensors.

    Returns:
        The update's diagnostics: losses and minibatch KL averaged over the steps that took
        them, ``rollout_kl`` (the last whole-rollout KL measured; absent under the
        ``minibatch`` rule or without a target), ``epochs`` (value epochs begun),
        ``policy_epochs`` and minibatch counts.
    """
    value_scale.update(data["returns"].cpu().numpy())
    targets = value_scale.to_normalised(data["returns"])
    advantages = data["advantages"]
    per_minibatch = config.normalize_advantages and config.advantage_scope == "minibatch"
    if config.normalize_advantages and not per_minibatch:
        advantages = normalise_advantages(advantages)
    policy_params = optimizers["policy"].param_groups[0]["params"]
    value_params = optimizers["value"].param_groups[0]["params"]
    stop = KLStop(config.kl_stop, config.target_kl)
    sums = {"loss/policy": 0.0, "loss/value": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
    policy_steps, value_steps, epochs_begun = 0, 0, 0

    def rollout_kl() -> float:
        log_probs = gaussian_policy_log_probs(policy, data["obs"], data["actions"])
        return float(approx_kl(log_probs, data["log_probs"]))

    for epoch in range(config.epochs):
        for idx in epoch_minibatches(len(targets), config.minibatch_size, rng):
            mb = Minibatch(
                data["obs"][idx],
                data["actions"][idx],
                data["log_probs"][idx],
                normalise_advantages(advantages[idx]) if per_minibatch else advantages[idx],
                targets[idx],
            )
            # Losses and exact gradients by hand (losses.py): autograd's per-op cost dominates.
            stepping_policy = stop.policy_active
            if stepping_policy:
                terms = policy_terms_and_grads(
                    policy, mb, config.clip_eps, config.ent_coef, stop.minibatch_limit
                )
                if terms is None:  # SB3's rule: the whole update ends here
                    stop.stop_update()
                    break
                sums["loss/policy"] += terms.policy_loss.item()
                sums["approx_kl"] += terms.approx_kl.item()
                sums["clip_fraction"] += terms.clip_fraction.item()
                policy_steps += 1
            sums["loss/value"] += value_loss_and_grads(
                value, mb.obs, mb.returns, config.vf_coef
            ).item()
            value_steps, epochs_begun = value_steps + 1, epoch + 1
            if config.max_grad_norm is not None:
                # Jointly while both train (as one optimiser over both networks would clip).
                clip_grad_norm(
                    policy_params + value_params if stepping_policy else value_params,
                    config.max_grad_norm,
                )
            if stepping_policy:
                optimizers["policy"].step()
            optimizers["value"].step()
        if stop.ended:
            break
        stop.end_epoch(rollout_kl)
    metrics = {
        "loss/policy": sums["loss/policy"] / max(policy_steps, 1),
        "approx_kl": sums["approx_kl"] / max(policy_steps, 1),
        "clip_fraction": sums["clip_fraction"] / max(policy_steps, 1),
        "loss/value": sums["loss/value"] / max(value_steps, 1),
    }
    with torch.no_grad():
        predicted = value_scale.to_returns(value(data["obs"]))
        metrics["explained_variance"] = explained_variance(predicted, data["returns"])
        metrics["entropy"] = float(gaussian_entropy(policy.log_std))
        metrics["policy_std"] = float(policy.log_std.exp().mean())
    return metrics | stop.metrics(epochs_begun, value_steps, policy_steps)


def sample_gaussian(
    mean: Tensor, std: Tensor, log_prob_shift: Tensor, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """Actions ``mean + std * noise`` and their log-densities, read off the noise itself.

    Args:
        mean: ``(N, A)``; std: ``(A,)``; log_prob_shift: ``sum(log_std) + A/2 log(2 pi)``.

    Returns:
        ``(N, A)`` actions and ``(N,)`` log-probabilities: with ``z = (a - mu) / std = noise``,
        ``log p = -|noise|^2 / 2 - log_prob_shift``, which saves recomputing ``z``.
    """
    noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    actions = torch.addcmul(mean, noise, std)
    return actions, noise.square().sum(-1).mul_(-0.5).sub_(log_prob_shift)


def train(
    config: PPOConfig,
    env: EnvSpec,
    seed: int,
    budget: Budget,
    callback: ProgressCallback | None = None,
    device: torch.device | str = "cpu",
    checkpointing: Checkpointing | None = None,
) -> TrainResult:
    """Train PPO on ``env`` until ``budget`` is spent; ``callback`` gets a report per update.

    ``checkpointing`` saves the resumable training state on its schedule and/or resumes from
    one (``gppo.algorithms.training_state``).
    """
    device = torch.device(device)
    torch.manual_seed(seed)
    loop = EnvLoop.open(env, seed, config.normalize_obs, device, config.action_handling)
    modules = build_modules(config, loop.obs_dim, loop.act_dim)
    policy, value = modules["policy"], modules["value"]
    assert isinstance(policy, GaussianPolicy) and isinstance(value, ValueNet)
    for module in modules.values():
        module.to(device)
    # One flat tensor per network, so Adam and clipping run once per network, not per weight;
    # one optimiser per network, so the value function can step alone (KL early stopping).
    fused = device.type in ("cpu", "cuda")
    optimizers: dict[str, torch.optim.Optimizer] = {
        name: torch.optim.Adam([flatten_parameters(net)], lr=lr, eps=config.adam_eps, fused=fused)
        for name, net, lr in (
            ("policy", policy, config.policy_lr),
            ("value", value, config.value_lr),
        )
    }
    value_scale = ValueScale(config.normalize_values)
    generator = torch.Generator(device).manual_seed(seed)
    rng = np.random.default_rng(seed)
    rollout = Rollout(config.rollout_steps, loop.num_envs, loop.obs_dim, loop.act_dim)
    log_prob_const = 0.5 * math.log(2.0 * math.pi) * loop.act_dim
    frozen: dict[str, Tensor] = {}  # what one rollout's actions need of the frozen parameters

    def freeze() -> None:
        """Called before each rollout: parameters do not change while it runs."""
        with torch.no_grad():
            frozen["std"] = policy.log_std.exp()
            frozen["log_prob_shift"] = policy.log_std.sum() + log_prob_const

    def value_fn(obs: Tensor) -> Tensor:
        return value_scale.to_returns(mlp_forward(value.net, obs)[0].squeeze(-1))

    def policy_step(obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        # The hot path of a rollout: no autograd.
        mean = mlp_forward(policy.mean_net, obs)[0]
        actions, log_probs = sample_gaussian(
            mean, frozen["std"], frozen["log_prob_shift"], generator
        )
        return actions, log_probs, value_fn(obs)

    def iteration(steps: int) -> dict[str, float]:
        t0 = time.perf_counter()
        freeze()
        loop.collect(rollout, steps, policy_step, value_fn)
        t1 = time.perf_counter()
        data = flatten_rollout(rollout, steps, config.gamma, config.gae_lambda, device)
        metrics = update(config, policy, value, optimizers, data, value_scale, rng)
        metrics["time/rollout_s"] = t1 - t0
        metrics["time/update_s"] = time.perf_counter() - t1
        return metrics

    agent = Agent(policy, loop.normalizer, loop.scaler, device)
    parts = RunParts(modules, optimizers, generator, rng, {"value_scale": value_scale})
    try:
        checkpointer = start_checkpointer(("ppo", config, env, seed), parts, loop, checkpointing)
        failing = failing_stop(
            config.stop_failing_every, config.stop_failing_window, config.stop_failing_below
        )
        run_iterations(
            loop, budget, config.rollout_steps, iteration, callback, agent, checkpointer, failing
        )
    finally:
        loop.envs.close()
    return TrainResult(
        agent=agent,
        modules=modules,
        optimizers=optimizers,
        env_steps=loop.env_steps,
        episodes=loop.tracker.count,
        episode_returns=loop.returns,
        episode_lengths=loop.lengths,
        extra_state={"value_scale": value_scale.stats.state_dict()},
    )
