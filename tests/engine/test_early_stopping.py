"""KL early stopping in PPO's and GPPO's updates: the whole-rollout rule (the default) and SB3's
per-minibatch rule, on rollouts built so that the rules must disagree.

A rollout's "old" log-probabilities are the current policy's own, except where a test plants a
discrepancy: one sample with log-ratio -5 adds ``(e^-5 - 1 + 5) / n`` ~ 4/n to the KL of
whatever set it is in, which is above the limit (1.5 x 0.01) for a minibatch of 64 and below it
for the whole rollout of 512, whichever minibatch the shuffle puts it in.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from gppo.algorithms import gppo as gppo_alg
from gppo.algorithms import ppo as ppo_alg
from gppo.algorithms.buffers import Minibatch, epoch_minibatches
from gppo.algorithms.early_stopping import KLStop, approx_kl
from gppo.algorithms.losses import gaussian_policy_log_probs, ppo_terms_and_grads
from gppo.algorithms.ppo_config import PPOConfig
from gppo.algorithms.value_scale import ValueScale
from gppo.models.flat import clip_grad_norm, flatten_parameters, flatten_tensors
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.mlp import GaussianPolicy, ValueNet

N, OBS, ACT = 512, 4, 2


def _ppo(config: PPOConfig, seed: int = 0) -> tuple[GaussianPolicy, ValueNet, dict[str, Any]]:
    torch.manual_seed(seed)
    modules = ppo_alg.build_modules(config, OBS, ACT)
    policy, value = modules["policy"], modules["value"]
    assert isinstance(policy, GaussianPolicy)
    assert isinstance(value, ValueNet)
    optimizers = {
        "policy": torch.optim.Adam([flatten_parameters(policy)], lr=config.policy_lr, eps=1e-5),
        "value": torch.optim.Adam([flatten_parameters(value)], lr=config.value_lr, eps=1e-5),
    }
    return policy, value, optimizers


def _ppo_data(policy: GaussianPolicy, log_ratio: dict[int, float]) -> dict[str, torch.Tensor]:
    """A rollout whose log-ratio ``log pi - log pi_old`` is ``log_ratio[i]`` at ``i``, else 0."""
    g = torch.Generator().manual_seed(1)
    obs, actions = torch.randn(N, OBS, generator=g), torch.randn(N, ACT, generator=g)
    old = gaussian_policy_log_probs(policy, obs, actions).clone()
    for i, r in log_ratio.items():
        old[i] -= r
    returns = torch.randn(N, generator=g)
    return {
        "obs": obs,
        "actions": actions,
        "log_probs": old,
        "values": torch.zeros(N),
        "advantages": torch.randn(N, generator=g),
        "returns": returns,
    }


def _flat(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


# A policy learning rate this small keeps the policy's own drift negligible against the
# planted discrepancy, so each test controls exactly which KLs are above the limit.
TINY = {"policy_lr": 1e-7, "epochs": 4, "minibatch_size": 64, "target_kl": 0.01}


def test_the_premise_one_minibatch_above_the_limit_the_rollout_below() -> None:
    policy, _, _ = _ppo(PPOConfig(**TINY))
    data = _ppo_data(policy, {7: -5.0})
    limit = 1.5 * 0.01
    now = gaussian_policy_log_probs(policy, data["obs"], data["actions"])
    assert approx_kl(now, data["log_probs"]).item() < limit
    batches = epoch_minibatches(N, 64, np.random.default_rng(0))
    kls = [approx_kl(now[idx], data["log_probs"][idx]).item() for idx in batches]
    assert sum(kl > limit for kl in kls) == 1


def test_ppo_rollout_rule_runs_every_epoch_when_only_a_minibatch_exceeds() -> None:
    config = PPOConfig(**TINY)
    policy, value, optimizers = _ppo(config)
    data = _ppo_data(policy, {7: -5.0})
    metrics = ppo_alg.update(
        config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(0)
    )
    assert metrics["epochs"] == config.epochs
    assert metrics["policy_epochs"] == config.epochs
    assert metrics["policy_minibatches"] == metrics["minibatches"] == config.epochs * N // 64
    assert metrics["rollout_kl"] < 0.015


def test_ppo_minibatch_rule_stops_the_whole_update_on_that_minibatch() -> None:
    config = PPOConfig(**TINY, kl_stop="minibatch")
    policy, value, optimizers = _ppo(config)
    data = _ppo_data(policy, {7: -5.0})
    metrics = ppo_alg.update(
        config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(0)
    )
    # The planted sample's minibatch in the first epoch ends the update before its step.
    position = next(
        k
        for k, idx in enumerate(epoch_minibatches(N, 64, np.random.default_rng(0)))
        if 7 in idx.tolist()
    )
    assert metrics["minibatches"] == metrics["policy_minibatches"] == position
    assert metrics["epochs"] == (1 if position > 0 else 0)
    assert "rollout_kl" not in metrics


def test_ppo_value_function_keeps_all_its_steps_after_the_policy_stops() -> None:
    """Every sample at log-ratio 0.3: the rollout's KL (0.050) is above the limit from the
    first epoch on, so the policy takes exactly one epoch of steps and the value all four."""
    config = PPOConfig(**TINY)
    policy, value, optimizers = _ppo(config)
    data = _ppo_data(policy, dict.fromkeys(range(N), 0.3))
    metrics = ppo_alg.update(
        config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(0)
    )
    assert metrics["policy_epochs"] == 1
    assert metrics["policy_minibatches"] == N // 64
    assert metrics["epochs"] == config.epochs
    assert metrics["minibatches"] == config.epochs * N // 64
    assert metrics["rollout_kl"] > 0.015
    assert optimizers["value"].state_dict()["state"][0]["step"] == config.epochs * N // 64
    assert optimizers["policy"].state_dict()["state"][0]["step"] == N // 64
    # The policy ends exactly where one epoch left it (the same start, rebuilt); the value does
    # not.
    one = PPOConfig(**{**TINY, "epochs": 1})
    p1, v1, o1 = _ppo(one)
    ppo_alg.update(one, p1, v1, o1, data, ValueScale(True), np.random.default_rng(0))
    assert torch.equal(_flat(policy), _flat(p1))
    assert not torch.equal(_flat(value), _flat(v1))


def _old_update(
    config: PPOConfig,
    policy: GaussianPolicy,
    value: ValueNet,
    data: dict[str, torch.Tensor],
    rng: np.random.Generator,
) -> int:
    """The update as it was before the whole-rollout rule: one Adam over both networks, the
    first minibatch with KL above 1.5 x target ends everything. Returns the steps taken."""
    params = [flatten_parameters(policy), flatten_parameters(value)]
    optimizer = torch.optim.Adam(
        [
            {"params": [params[0]], "lr": config.policy_lr},
            {"params": [params[1]], "lr": config.value_lr},
        ],
        eps=config.adam_eps,
    )
    scale = ValueScale(True)
    scale.update(data["returns"].numpy())
    targets = scale.to_normalised(data["returns"])
    adv = data["advantages"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    steps = 0
    for _ in range(config.epochs):
        for idx in epoch_minibatches(len(targets), config.minibatch_size, rng):
            mb = Minibatch(
                data["obs"][idx], data["actions"][idx], data["log_probs"][idx], adv[idx],
                targets[idx],
            )  # fmt: skip
            terms = ppo_terms_and_grads(
                policy, value, mb, config.clip_eps, config.vf_coef, config.ent_coef, 0.015
            )
            if terms is None:
                return steps
            clip_grad_norm(params, 0.5)
            optimizer.step()
            steps += 1
    return steps


@pytest.mark.parametrize("planted", [{7: -5.0}, {}])
def test_ppo_minibatch_rule_reproduces_the_earlier_update(planted: dict[int, float]) -> None:
    """SB3's rule gives the same networks as the earlier single-optimiser update, bit for bit,
    whether it stops (a planted sample) or runs every epoch (a normal learning rate)."""
    config = PPOConfig(epochs=4, minibatch_size=64, kl_stop="minibatch")
    policy, value, optimizers = _ppo(config)
    data = _ppo_data(policy, planted)
    torch.manual_seed(0)
    ref_policy, ref_value = ppo_alg.build_modules(config, OBS, ACT).values()
    ref_policy.load_state_dict(policy.state_dict())
    ref_value.load_state_dict(value.state_dict())
    assert isinstance(ref_policy, GaussianPolicy)
    assert isinstance(ref_value, ValueNet)
    steps = _old_update(config, ref_policy, ref_value, data, np.random.default_rng(3))
    metrics = ppo_alg.update(
        config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(3)
    )
    assert metrics["minibatches"] == steps
    assert (steps < config.epochs * N // 64) == bool(planted)
    assert torch.equal(_flat(policy), _flat(ref_policy))
    assert torch.equal(_flat(value), _flat(ref_value))


# --- GPPO -----------------------------------------------------------------------------------


def _gppo(architecture: str, **overrides: Any) -> tuple[gppo_alg.GPPOConfig, GPActorCritic, Any]:
    config = gppo_alg.GPPOConfig(
        num_inducing=8,
        num_sigma_points=3,
        policy_hidden=(2,),
        value_hidden=(2,),
        architecture=architecture,  # type: ignore[arg-type]
        minibatch_size=64,
        **{"epochs": 3, **overrides},
    )
    torch.manual_seed(0)
    model = gppo_alg.build_modules(config, OBS, ACT)["model"]
    assert isinstance(model, GPActorCritic)
    optimizers = {
        name: torch.optim.Adam([flatten_tensors(params)], lr=config.lr, eps=1e-5)
        for name, params in zip(("policy", "value"), model.parameter_split(), strict=True)
    }
    return config, model, optimizers


def _gppo_data(model: GPActorCritic, log_ratio: dict[int, float]) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    obs, actions = torch.randn(N, OBS, generator=g), torch.randn(N, ACT, generator=g)
    with torch.no_grad():
        old = model.policy(model.factorise(), obs).log_prob(actions).clone()
    for i, r in log_ratio.items():
        old[i] -= r
    return {
        "obs": obs,
        "actions": actions,
        "log_probs": old,
        "advantages": torch.randn(N, generator=g),
        "targets": torch.randn(N, generator=g),
    }


@pytest.mark.parametrize("architecture", ["separate", "shared_trunk"])
def test_gppo_rollout_rule_runs_every_epoch_when_only_a_minibatch_exceeds(
    architecture: str,
) -> None:
    config, model, optimizers = _gppo(architecture, lr=1e-7)
    data = _gppo_data(model, {7: -5.0})
    metrics = gppo_alg.update(config, model, optimizers, data, np.random.default_rng(0), 0)
    assert metrics["policy_epochs"] == metrics["epochs"] == config.epochs
    assert metrics["rollout_kl"] < 0.015
    config, model, optimizers = _gppo(architecture, lr=1e-7, kl_stop="minibatch")
    metrics = gppo_alg.update(config, model, optimizers, data, np.random.default_rng(0), 0)
    assert metrics["minibatches"] < config.epochs * N // 64


@pytest.mark.parametrize("architecture", ["separate", "shared_trunk"])
def test_gppo_value_side_trains_on_and_the_policy_side_is_left_alone(architecture: str) -> None:
    config, model, optimizers = _gppo(architecture)
    data = _gppo_data(model, dict.fromkeys(range(N), 0.3))
    policy_side, value_side = model.parameter_split()
    names = {id(p): name for name, p in model.named_parameters()}
    assert not {names[id(p)] for p in value_side} & {"raw_weights", "raw_policy_noise"}
    if architecture == "shared_trunk":
        assert all(not names[id(p)].startswith("trunk") for p in value_side)
    metrics = gppo_alg.update(config, model, optimizers, data, np.random.default_rng(0), 0)
    assert metrics["policy_epochs"] == 1
    assert metrics["epochs"] == config.epochs
    assert metrics["minibatches"] == config.epochs * N // 64
    # The same start, rebuilt, trained for one epoch: the policy side must end where it did.
    cfg1, m1, o1 = _gppo(architecture, epochs=1)
    gppo_alg.update(cfg1, m1, o1, data, np.random.default_rng(0), 0)
    p1, v1 = m1.parameter_split()
    for a, b in zip(policy_side, p1, strict=True):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(value_side, v1, strict=True))


def test_kl_stop_state_measures_only_under_the_rollout_rule() -> None:
    calls: list[int] = []

    def measure() -> float:
        calls.append(1)
        return 0.02

    stop = KLStop("minibatch", 0.01)
    stop.end_epoch(measure)
    assert stop.policy_active
    assert not calls
    assert stop.policy_epochs == 1
    stop = KLStop("rollout", None)
    stop.end_epoch(measure)
    assert stop.policy_active
    assert not calls
    stop = KLStop("rollout", 0.01)
    stop.end_epoch(measure)
    assert not stop.policy_active
    assert calls == [1]
    assert stop.rollout_kl == 0.02
    stop.end_epoch(measure)  # already stopped: no more measurements, no more policy epochs
    assert calls == [1]
    assert stop.policy_epochs == 1
