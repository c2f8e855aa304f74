"""PPO's whole update (epochs, minibatches, fused Adam, gradient clipping, advantage and value
normalisation, the KL stop) against a reference written with autograd and ``torch.optim.Adam``.

The reference is the textbook loop: per minibatch the joint loss
``L_clip - c2 H + c1 0.5 (V - target)^2``, ``clip_grad_norm_`` over both networks, one Adam step
each; once the policy's KL over the whole rollout exceeds 1.5 x target after an epoch, the loss
is the value term alone, clipped and stepped over the value network only. Everything runs in
float64, so hand-written gradients and fused Adam must agree with it to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gppo.algorithms import ppo as ppo_alg
from gppo.algorithms.buffers import epoch_minibatches
from gppo.algorithms.losses import clipped_surrogate
from gppo.algorithms.ppo_config import PPOConfig
from gppo.algorithms.value_scale import ValueScale
from gppo.models.flat import flatten_parameters
from gppo.models.mlp import GaussianPolicy, ValueNet, gaussian_entropy, gaussian_log_prob

F64 = torch.float64
N, OBS, ACT = 256, 5, 2


def _nets(config: PPOConfig) -> tuple[GaussianPolicy, ValueNet]:
    torch.manual_seed(11)
    modules = ppo_alg.build_modules(config, OBS, ACT)
    policy, value = modules["policy"].to(F64), modules["value"].to(F64)
    assert isinstance(policy, GaussianPolicy)
    assert isinstance(value, ValueNet)
    return policy, value


def _data(policy: GaussianPolicy) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(12)
    obs = torch.randn(N, OBS, generator=g, dtype=F64)
    with torch.no_grad():
        actions = policy(obs) + torch.randn(N, ACT, generator=g, dtype=F64)
        old = gaussian_log_prob(actions, policy(obs), policy.log_std)
    return {
        "obs": obs,
        "actions": actions,
        "log_probs": old,
        "values": torch.zeros(N, dtype=F64),
        "advantages": 3.0 * torch.randn(N, generator=g, dtype=F64) + 1.0,
        "returns": 20.0 * torch.randn(N, generator=g, dtype=F64) + 50.0,
    }


def _reference(
    config: PPOConfig, policy: GaussianPolicy, value: ValueNet, data: dict[str, torch.Tensor]
) -> tuple[int, int]:
    """The textbook update; returns (policy steps, value steps)."""
    opt_pi = torch.optim.Adam(policy.parameters(), lr=config.policy_lr, eps=config.adam_eps)
    opt_v = torch.optim.Adam(value.parameters(), lr=config.value_lr, eps=config.adam_eps)
    returns = data["returns"].numpy()
    mean, var = returns.mean(), returns.var()  # a fresh scale's statistics after one update
    targets = (data["returns"] - mean) / float(np.sqrt(var + 1e-8))
    adv = data["advantages"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    rng = np.random.default_rng(5)
    policy_on, steps = True, [0, 0]
    assert config.target_kl is not None
    for _ in range(config.epochs):
        for idx in epoch_minibatches(N, config.minibatch_size, rng):
            obs = data["obs"][idx]
            value_loss = 0.5 * (value(obs) - targets[idx]).pow(2).mean()
            loss = config.vf_coef * value_loss
            if policy_on:
                logp = gaussian_log_prob(data["actions"][idx], policy(obs), policy.log_std)
                surrogate = clipped_surrogate(logp, data["log_probs"][idx], adv[idx], 0.2)
                loss = loss + surrogate.loss - config.ent_coef * gaussian_entropy(policy.log_std)
            opt_pi.zero_grad()
            opt_v.zero_grad()
            loss.backward()
            params = (
                [*policy.parameters(), *value.parameters()] if policy_on else [*value.parameters()]
            )
            assert config.max_grad_norm is not None
            torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            if policy_on:
                opt_pi.step()
                steps[0] += 1
            opt_v.step()
            steps[1] += 1
        if policy_on:
            with torch.no_grad():
                logp = gaussian_log_prob(data["actions"], policy(data["obs"]), policy.log_std)
                log_ratio = logp - data["log_probs"]
                kl = (log_ratio.exp() - 1 - log_ratio).mean().item()
            policy_on = kl <= 1.5 * config.target_kl
    return steps[0], steps[1]


@pytest.mark.parametrize("ent_coef", [0.0, 0.01])
def test_ppo_update_matches_an_autograd_reference(ent_coef: float) -> None:
    config = PPOConfig(
        epochs=6, minibatch_size=48, policy_lr=3e-3, value_lr=1e-3, ent_coef=ent_coef,
        max_grad_norm=0.5, target_kl=0.01,
    )  # fmt: skip
    policy, value = _nets(config)
    ref_policy, ref_value = _nets(config)
    data = _data(policy)
    pi_steps, v_steps = _reference(config, ref_policy, ref_value, data)
    assert 0 < pi_steps < v_steps == config.epochs * 6  # the KL stop fired mid-update
    optimizers = {
        "policy": torch.optim.Adam([flatten_parameters(policy)], lr=3e-3, eps=1e-5, fused=True),
        "value": torch.optim.Adam([flatten_parameters(value)], lr=1e-3, eps=1e-5, fused=True),
    }
    metrics = ppo_alg.update(
        config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(5)
    )
    assert metrics["policy_minibatches"] == pi_steps
    assert metrics["minibatches"] == v_steps
    for ours, ref in ((policy, ref_policy), (value, ref_value)):
        for (name, a), b in zip(ours.named_parameters(), ref.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11, msg=name)


def test_rollout_log_probs_are_the_gaussian_log_density_of_the_sampled_actions() -> None:
    g = torch.Generator().manual_seed(3)
    mean = torch.randn(500, 3, generator=g, dtype=F64)
    log_std = torch.tensor([-1.0, 0.0, 0.7], dtype=F64)
    shift = log_std.sum() + 1.5 * np.log(2 * np.pi)
    actions, log_probs = ppo_alg.sample_gaussian(mean, log_std.exp(), shift, g)
    expected = torch.distributions.Normal(mean, log_std.exp()).log_prob(actions).sum(-1)
    torch.testing.assert_close(log_probs, expected, rtol=1e-12, atol=1e-12)
    # The samples have the policy's spread (the noise is scaled by std, not by log_std).
    z = (actions - mean) / log_std.exp()
    assert abs(z.std().item() - 1.0) < 0.05
