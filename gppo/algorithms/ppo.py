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
from contextlib import closing

import numpy as np
import torch
from torch import Tensor, nn

from gppo.agent import Agent
from gppo.algorithms.buffers import Minibatch, Rollout, flatten_rollout
from gppo.algorithms.early_stopping import KLStop, MinibatchStep, approx_kl, kl_stopped_epochs
from gppo.algorithms.failing_stop import failing_stop
from gppo.algorithms.losses import (
    explained_variance,
    gaussian_policy_log_probs,
    normalise_advantages,
    policy_terms_and_grads,
    value_loss_and_grads,
)
from gppo.algorithms.ppo_config import PPOConfig
from gppo.algorithms.reporting import report_update
from gppo.algorithms.result import TrainResult
from gppo.algorithms.rollout import EnvLoop
from gppo.algorithms.task import TrainingTask
from gppo.algorithms.training_state import RunParts, start_checkpointer
from gppo.algorithms.value_scale import ValueScale
from gppo.models.backprop import mlp_forward
from gppo.models.flat import flatten_parameters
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

    def grads(step: MinibatchStep) -> dict[str, Tensor] | None:
        # Losses and exact gradients by hand (losses.py): autograd's per-op cost dominates.
        idx = step.indices
        mb = Minibatch(
            data["obs"][idx],
            data["actions"][idx],
            data["log_probs"][idx],
            normalise_advantages(advantages[idx]) if per_minibatch else advantages[idx],
            targets[idx],
        )
        terms: dict[str, Tensor] = {}
        if step.policy_active:
            policy_terms = policy_terms_and_grads(
                policy, mb, config.clip_eps, config.ent_coef, step.kl_limit
            )
            if policy_terms is None:
                return None
            terms["loss/policy"] = policy_terms.policy_loss
            terms["approx_kl"] = policy_terms.approx_kl
            terms["clip_fraction"] = policy_terms.clip_fraction
        terms["loss/value"] = value_loss_and_grads(value, mb.obs, mb.returns, config.vf_coef)
        return terms

    def rollout_kl() -> float:
        log_probs = gaussian_policy_log_probs(policy, data["obs"], data["actions"])
        return float(approx_kl(log_probs, data["log_probs"]))

    walked = kl_stopped_epochs(
        KLStop(config.kl_stop, config.target_kl),
        config.epochs,
        len(targets),
        config.minibatch_size,
        rng,
        grads,
        optimizers,
        config.max_grad_norm,
        rollout_kl,
    )
    # A term no minibatch produced (an update that stopped at once) reads 0.
    metrics = dict.fromkeys(("loss/policy", "approx_kl", "clip_fraction", "loss/value"), 0.0)
    metrics |= {k: v for k, v in walked.items() if k in metrics}
    with torch.no_grad():
        predicted = value_scale.to_returns(value(data["obs"]))
        metrics["explained_variance"] = explained_variance(predicted, data["returns"])
        metrics["entropy"] = float(gaussian_entropy(policy.log_std))
        metrics["policy_std"] = float(policy.log_std.exp().mean())
    return metrics | {k: v for k, v in walked.items() if k not in metrics}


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


def train(config: PPOConfig, task: TrainingTask) -> TrainResult:
    """Train PPO on the task's env until its budget is spent; its callback hears each update.

    Each update: a rollout of ``config.rollout_steps`` per env with the Gaussian policy, GAE
    over it (:func:`flatten_rollout`), then :func:`update`'s KL-stopped epochs. ``checkpointing``
    saves the resumable training state on its schedule and/or resumes from one
    (``gppo.algorithms.training_state``).
    """
    env, seed, budget, callback = task.env, task.seed, task.budget, task.callback
    device, checkpointing = torch.device(task.device), task.checkpointing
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

    def value_fn(obs: Tensor) -> Tensor:
        return value_scale.to_returns(mlp_forward(value.net, obs)[0].squeeze(-1))

    def policy_step(obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        # The hot path of a rollout: no autograd; std and shift are the rollout's (below).
        mean = mlp_forward(policy.mean_net, obs)[0]
        actions, log_probs = sample_gaussian(mean, std, log_prob_shift, generator)
        return actions, log_probs, value_fn(obs)

    agent = Agent(policy, loop.normalizer, loop.scaler, device)
    parts = RunParts(modules, optimizers, generator, rng, {"value_scale": value_scale})
    with closing(loop.envs):
        checkpointer = start_checkpointer(("ppo", config, env, seed), parts, loop, checkpointing)
        failing = failing_stop(
            config.stop_failing_every, config.stop_failing_window, config.stop_failing_below
        )
        while not budget.done(loop.env_steps, loop.tracker.count):
            steps = loop.rollout_length(budget, config.rollout_steps)
            t0 = time.perf_counter()
            with torch.no_grad():  # the parameters do not change while a rollout runs
                std = policy.log_std.exp()
                log_prob_shift = policy.log_std.sum() + log_prob_const
            loop.collect(rollout, steps, policy_step, value_fn)
            t1 = time.perf_counter()
            data = flatten_rollout(rollout, steps, config.gamma, config.gae_lambda, device)
            metrics = update(config, policy, value, optimizers, data, value_scale, rng)
            if report_update(loop, budget, metrics, t0, t1, callback, agent, checkpointer, failing):
                break
    extra_state = {"value_scale": value_scale.stats.state_dict()}
    return TrainResult.of_run(loop, agent, modules, optimizers, extra_state)
