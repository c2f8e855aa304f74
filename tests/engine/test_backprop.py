"""The hand-written gradients (models/backprop.py, PPO's and DDPG's updates) against autograd."""

from __future__ import annotations

import copy

import pytest
import torch

from gppo.algorithms.buffers import Minibatch, ReplayTransitions
from gppo.algorithms.ddpg import build_modules, update_step
from gppo.algorithms.ddpg_config import DDPGConfig
from gppo.algorithms.losses import clipped_surrogate, ppo_terms_and_grads
from gppo.models.backprop import mlp_backward, mlp_forward
from gppo.models.flat import clip_grad_norm, flatten_parameters
from gppo.models.mlp import GaussianPolicy, ValueNet, gaussian_entropy, gaussian_log_prob, mlp

F64 = torch.float64


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_mlp_forward_backward_match_autograd(activation: str) -> None:
    torch.manual_seed(0)
    net = mlp([5, 7, 7, 3], activation).to(F64)  # type: ignore[arg-type]
    flatten_parameters(net)
    x = torch.randn(11, 5, dtype=F64, requires_grad=True)
    g = torch.randn(11, 3, dtype=F64)
    out, saved = mlp_forward(net, x.detach())
    d_input = mlp_backward(net, saved, g, input_grad=True)
    ours = [p.grad.clone() for p in net.parameters()]  # type: ignore[union-attr]
    for p in net.parameters():
        p.grad = None
    (net(x) * g).sum().backward()
    torch.testing.assert_close(out, net(x).detach())
    for mine, p in zip(ours, net.parameters(), strict=True):
        torch.testing.assert_close(mine, p.grad)
    torch.testing.assert_close(d_input, x.grad)


def test_mlp_backward_without_param_grads_leaves_grads_alone() -> None:
    torch.manual_seed(1)
    net = mlp([4, 6, 2], "relu").to(F64)
    flat = flatten_parameters(net)
    flat.grad.fill_(7.0)  # type: ignore[union-attr]
    _, saved = mlp_forward(net, torch.randn(3, 4, dtype=F64))
    mlp_backward(net, saved, torch.ones(3, 2, dtype=F64), param_grads=False, input_grad=True)
    assert torch.all(flat.grad == 7.0)  # type: ignore[union-attr]


def test_flat_parameters_are_views_and_grads_accumulate_in_place() -> None:
    torch.manual_seed(2)
    net = mlp([3, 4, 1], "tanh")
    reference = copy.deepcopy(net)
    flat = flatten_parameters(net)
    x = torch.randn(5, 3)
    net(x).sum().backward()
    reference(x).sum().backward()
    offset = 0
    for p, q in zip(net.parameters(), reference.parameters(), strict=True):
        n = p.numel()
        torch.testing.assert_close(flat.grad[offset : offset + n].view_as(p), q.grad)  # type: ignore[index]
        torch.testing.assert_close(flat.data[offset : offset + n].view_as(p), q.data)
        offset += n
    assert offset == flat.numel()


def test_clip_grad_norm_matches_torch() -> None:
    torch.manual_seed(3)
    a, b = torch.nn.Parameter(torch.randn(10)), torch.nn.Parameter(torch.randn(4))
    a.grad, b.grad = torch.randn(10) * 3, torch.randn(4) * 3
    a2, b2 = torch.nn.Parameter(a.data.clone()), torch.nn.Parameter(b.data.clone())
    a2.grad, b2.grad = a.grad.clone(), b.grad.clone()
    norm = clip_grad_norm([a, b], 0.5)
    ref = torch.nn.utils.clip_grad_norm_([a2, b2], 0.5)
    torch.testing.assert_close(norm, ref)
    torch.testing.assert_close(a.grad, a2.grad)
    torch.testing.assert_close(b.grad, b2.grad)


@pytest.mark.parametrize("ent_coef", [0.0, 0.05])
def test_ppo_terms_and_grads_match_autograd(ent_coef: float) -> None:
    """The clipped objective with many clipped samples (log-probs perturbed by 0.3)."""
    torch.manual_seed(4)
    policy = GaussianPolicy(5, 3, (8, 8), "tanh", -0.3).to(F64)
    value = ValueNet(5, (8, 8), "tanh").to(F64)
    with torch.no_grad():
        for p in policy.mean_net.parameters():
            p.normal_(0, 0.5)
    flat_pi, flat_v = flatten_parameters(policy), flatten_parameters(value)
    n = 64
    obs, actions = torch.randn(n, 5, dtype=F64), torch.randn(n, 3, dtype=F64)
    with torch.no_grad():
        old = gaussian_log_prob(actions, policy(obs), policy.log_std) + 0.3 * torch.randn(
            n, dtype=F64
        )
    batch = Minibatch(
        obs,
        actions,
        old,
        torch.randn(n, dtype=F64),
        torch.randn(n, dtype=F64),
    )
    terms = ppo_terms_and_grads(policy, value, batch, 0.2, 0.5, ent_coef, None)
    assert terms is not None
    ours = flat_pi.grad.clone(), flat_v.grad.clone()  # type: ignore[union-attr]
    flat_pi.grad.zero_()  # type: ignore[union-attr]
    flat_v.grad.zero_()  # type: ignore[union-attr]
    surrogate = clipped_surrogate(
        gaussian_log_prob(actions, policy(obs), policy.log_std), old, batch.advantages, 0.2
    )
    assert 0.2 < surrogate.clip_fraction.item() < 0.9  # the test exercises both branches
    value_loss = 0.5 * (value(obs) - batch.returns).pow(2).mean()
    loss = surrogate.loss + 0.5 * value_loss - ent_coef * gaussian_entropy(policy.log_std)
    loss.backward()
    torch.testing.assert_close(terms.policy_loss, surrogate.loss)
    torch.testing.assert_close(terms.value_loss, value_loss)
    torch.testing.assert_close(terms.approx_kl, surrogate.approx_kl)
    torch.testing.assert_close(terms.clip_fraction, surrogate.clip_fraction)
    torch.testing.assert_close(ours[0], flat_pi.grad)
    torch.testing.assert_close(ours[1], flat_v.grad)


def test_ppo_terms_stop_early_on_kl_before_touching_grads() -> None:
    torch.manual_seed(5)
    policy, value = GaussianPolicy(3, 2, (4,), "tanh", 0.0), ValueNet(3, (4,), "tanh")
    flat_pi = flatten_parameters(policy)
    flatten_parameters(value)
    flat_pi.grad.fill_(1.0)  # type: ignore[union-attr]
    n = 16
    batch = Minibatch(
        torch.randn(n, 3),
        torch.randn(n, 2),
        torch.full((n,), -50.0),
        torch.randn(n),
        torch.randn(n),
    )
    assert ppo_terms_and_grads(policy, value, batch, 0.2, 0.5, 0.0, 0.015) is None
    assert torch.all(flat_pi.grad == 1.0)  # type: ignore[union-attr]


def test_ddpg_update_step_matches_autograd() -> None:
    torch.manual_seed(6)
    config = DDPGConfig(hidden=(16, 16))
    ours = {k: m.to(F64) for k, m in build_modules(config, 5, 2).items()}
    ref = copy.deepcopy(ours)
    # Fused, as training uses it; the reference is the plain per-tensor Adam.
    opt = {
        "actor": torch.optim.Adam([flatten_parameters(ours["actor"])], lr=1e-3, fused=True),
        "critic": torch.optim.Adam([flatten_parameters(ours["critic"])], lr=1e-3, fused=True),
    }
    ref_opt = {
        "actor": torch.optim.Adam(ref["actor"].parameters(), lr=1e-3),
        "critic": torch.optim.Adam(ref["critic"].parameters(), lr=1e-3),
    }
    n = 32
    batch = ReplayTransitions(
        torch.randn(n, 5, dtype=F64),
        torch.rand(n, 2, dtype=F64) * 2 - 1,
        torch.randn(n, dtype=F64),
        torch.randn(n, 5, dtype=F64),
        (torch.rand(n) < 0.2).to(F64),
    )
    for _ in range(3):
        q_loss, pi_loss = update_step(batch, ours, opt, config)
        with torch.no_grad():
            next_q = ref["critic_target"](batch.next_obs, ref["actor_target"](batch.next_obs))
            target = batch.rewards + config.gamma * (1 - batch.terminated) * next_q
        ref_q = (ref["critic"](batch.obs, batch.actions) - target).pow(2).mean()
        ref_opt["critic"].zero_grad()
        ref_q.backward()
        ref_opt["critic"].step()
        ref_pi = -ref["critic"](batch.obs, ref["actor"](batch.obs)).mean()
        ref_opt["actor"].zero_grad()
        ref_pi.backward()
        ref_opt["actor"].step()
        torch.testing.assert_close(q_loss, ref_q.detach())
        torch.testing.assert_close(pi_loss, ref_pi.detach())
    for name in ("actor", "critic"):
        for p, q in zip(ours[name].parameters(), ref[name].parameters(), strict=True):
            torch.testing.assert_close(p, q)
