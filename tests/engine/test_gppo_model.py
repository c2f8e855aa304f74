"""GPPO's model and objective: mixture maths, the fused kernel backward, the loss by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

from gppo.algorithms.gppo import build_modules, gppo_loss
from gppo.algorithms.gppo_config import GPPOConfig
from gppo.errors import NumericalError
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.kernel_marginals import KernelMarginals
from gppo.models.mixture import Mixture
from gppo.models.rbf_kernel import log_floor
from gppo.models.sigma_point_layer import SigmaPointLayer
from gppo.models.whitened_factor import WhitenedFactor

F64 = torch.float64


def _mixture(n: int = 3, k: int = 2, q: int = 4, seed: int = 0) -> Mixture:
    g = torch.Generator().manual_seed(seed)
    raw = torch.randn(q, generator=g, dtype=F64)
    return Mixture(
        raw - raw.logsumexp(0),
        2 * torch.randn(q, n, k, generator=g, dtype=F64),
        0.2 + torch.rand(q, n, k, generator=g, dtype=F64),
    )


def _draws(mixture: Mixture, count: int) -> torch.Tensor:
    """``count`` independent samples of every input's mixture: ``(count, n, k)``."""
    _, n, k = mixture.mean.shape
    repeated = Mixture(
        mixture.log_weights, mixture.mean.repeat(1, count, 1), mixture.var.repeat(1, count, 1)
    )
    return repeated.sample(torch.Generator().manual_seed(0)).view(count, n, k)


def test_mixture_moments_match_monte_carlo() -> None:
    mixture = _mixture()
    draws = _draws(mixture, 40000)
    mean, var = mixture.moments()
    torch.testing.assert_close(draws.mean(0), mean, atol=0.05, rtol=0)
    torch.testing.assert_close(draws.var(0), var, atol=0.0, rtol=0.04)


def test_one_dimensional_mixture_density_integrates_to_one() -> None:
    mixture = _mixture(n=1, k=1)
    grid = torch.linspace(-25, 25, 200001, dtype=F64)
    # The single input's mixture, evaluated at every grid point.
    one = Mixture(
        mixture.log_weights,
        mixture.mean.expand(-1, grid.numel(), -1),
        mixture.var.expand(-1, grid.numel(), -1),
    )
    density = one.log_prob(grid.unsqueeze(-1)).exp()
    integral = torch.trapezoid(density, grid)
    assert abs(integral.item() - 1.0) < 1e-6


def test_log_prob_is_logsumexp_of_weighted_components() -> None:
    mixture = _mixture(n=2, k=3)
    y = torch.randn(2, 3, dtype=F64)
    expected = torch.zeros(2, dtype=F64)
    for i in range(2):
        total = 0.0
        for q in range(mixture.mean.shape[0]):
            dens = 1.0
            for j in range(3):
                m, v = mixture.mean[q, i, j].item(), mixture.var[q, i, j].item()
                dens *= math.exp(-0.5 * (y[i, j].item() - m) ** 2 / v) / math.sqrt(2 * math.pi * v)
            total += math.exp(mixture.log_weights[q].item()) * dens
        expected[i] = math.log(total)
    torch.testing.assert_close(mixture.log_prob(y), expected)


def test_entropy_lower_bound_against_monte_carlo_and_closed_forms() -> None:
    mixture = _mixture(n=3, k=2, q=4)
    count = 40000
    draws = _draws(mixture, count)
    repeated = Mixture(
        mixture.log_weights, mixture.mean.repeat(1, count, 1), mixture.var.repeat(1, count, 1)
    )
    entropy_mc = -repeated.log_prob(draws.reshape(-1, 2)).view(count, 3).mean(0)
    bound = mixture.entropy_lower_bound()
    assert torch.all(bound <= entropy_mc + 0.02)
    assert torch.all(bound >= entropy_mc - 1.0)  # a useful bound, not an arbitrary number
    # One Gaussian: exactly k/2 (1 - log 2) below the exact entropy.
    single = Mixture(torch.zeros(1, dtype=F64), mixture.mean[:1], mixture.var[:1])
    exact = 0.5 * (torch.log(2 * math.pi * math.e * single.var[0])).sum(-1)
    torch.testing.assert_close(single.entropy_lower_bound(), exact - (1 - math.log(2)))
    # Far-apart components: H(weights) + sum_q w_q H(N_q) minus the same per-component gap.
    far = Mixture(mixture.log_weights, 1e3 * mixture.mean, mixture.var)
    w = mixture.log_weights.exp()
    h_comp = 0.5 * torch.log(2 * math.pi * math.e * mixture.var).sum(-1)  # (Q, n)
    separated = -(w * w.log()).sum() + (w.unsqueeze(-1) * h_comp).sum(0)
    torch.testing.assert_close(far.entropy_lower_bound(), separated - (1 - math.log(2)))


def _kernel_inputs(d: int, n: int, e: int, m: int, seed: int = 0) -> list[Tensor]:
    """Leaves of a KernelMarginals call: ``x_aug (d, n, e)``, ``z_aug (d, e, m)``,
    ``l_inv_t (d, m, m)``, ``alpha (d, m, 1)`` and ``c (d, m, 1)``, float64."""
    g = torch.Generator().manual_seed(seed)
    shapes = [(d, n, e), (d, e, m), (d, m, m), (d, m, 1), (d, m, 1)]
    return [(0.3 * torch.randn(s, generator=g, dtype=F64)).requires_grad_() for s in shapes]


def _kernel_call(leaves: list[Tensor]) -> tuple[Tensor, Tensor]:
    x_aug, z_aug, l_inv_t, alpha, c = leaves
    l_inv_t_alpha = torch.cat([l_inv_t, alpha], dim=-1)
    out: tuple[Tensor, Tensor] = KernelMarginals.apply(x_aug, z_aug, l_inv_t_alpha, c)
    return out


def _kernel_by_autograd(leaves: list[Tensor]) -> tuple[Tensor, Tensor]:
    """The same marginals in plain tensor algebra: mean ``k alpha``, var ``|k L^-T|^2 c``."""
    x_aug, z_aug, l_inv_t, alpha, c = leaves
    k = torch.exp(x_aug @ z_aug)
    return (k @ alpha).squeeze(-1), ((k @ l_inv_t).square() @ c).squeeze(-1)


def test_fused_kernel_backward_matches_autograd() -> None:
    leaves = _kernel_inputs(3, 20, 7, 5)
    mean, var = _kernel_call(leaves)
    g_mean, g_var = torch.randn_like(mean), torch.randn_like(var)
    grads = torch.autograd.grad((mean * g_mean).sum() + (var * g_var).sum(), leaves)
    ref_mean, ref_var = _kernel_by_autograd(leaves)
    ref = torch.autograd.grad((ref_mean * g_mean).sum() + (ref_var * g_var).sum(), leaves)
    torch.testing.assert_close(mean, ref_mean)
    torch.testing.assert_close(var, ref_var)
    for ours, theirs in zip(grads, ref, strict=True):
        torch.testing.assert_close(ours, theirs)
    # Central differences along a random direction, independent of autograd: the directional
    # derivative of <g, outputs> must equal <grads, direction>.
    direction = [torch.randn_like(x) for x in leaves]
    eps = 1e-6

    def objective(step: float) -> torch.Tensor:
        with torch.no_grad():
            m, v = _kernel_call([x + step * u for x, u in zip(leaves, direction, strict=True)])
        return (m * g_mean).sum() + (v * g_var).sum()

    numeric = (objective(eps) - objective(-eps)) / (2 * eps)
    analytic = sum((g * v).sum() for g, v in zip(grads, direction, strict=True))
    torch.testing.assert_close(analytic, numeric, rtol=1e-6, atol=1e-8)


def test_the_kernel_floor_changes_nothing_but_the_speed_of_exp() -> None:
    # Inputs so far from the inducing points that log k is about -700: every kernel value is
    # below float32's smallest normal number, where x86 exp leaves its fast path.
    for dtype in (torch.float32, F64):
        floor = log_floor(dtype)
        assert math.exp(floor) >= torch.finfo(dtype).tiny
        assert math.exp(floor) < 2 * torch.finfo(dtype).tiny
    torch.manual_seed(0)
    layer = SigmaPointLayer(4, 3, 16, 4, "linear", "mean_field", first=True, jitter=1e-4)
    x = torch.full((5, 4), 30.0, requires_grad=True)
    factors = layer.factorise()
    mean, var = layer.marginals(factors, x)
    # The posterior far away is the prior: the mean function and k(x, x) + jitter.
    torch.testing.assert_close(mean, layer.prior_mean(x), rtol=0, atol=1e-30)
    torch.testing.assert_close(var, factors.prior_var.expand(-1, 5), rtol=0, atol=1e-30)
    (mean.sum() + var.sum()).backward()
    assert x.grad is not None
    assert torch.isfinite(x.grad).all()
    # Only the mean function's gradient is left: the kernel's is below 1e-30.
    torch.testing.assert_close(
        x.grad, layer.mean_weight.sum(0).expand(5, -1).detach(), rtol=0, atol=1e-30
    )


def test_fused_kernel_backward_runs_once_and_says_so_if_asked_twice() -> None:
    # The backward reuses a saved buffer: a second backward must fail loudly, never quietly
    # return gradients computed from the overwritten buffer.
    leaves = _kernel_inputs(2, 6, 4, 3)
    mean, var = _kernel_call(leaves)
    (mean.sum() + var.sum()).backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="inplace"):
        (mean.sum() + var.sum()).backward()


def test_whitened_factor_gradient_matches_autograd_through_the_factorisation() -> None:
    g = torch.Generator().manual_seed(0)
    base = torch.randn(3, 9, 9, generator=g, dtype=F64)
    k = (base @ base.transpose(-1, -2) + 0.5 * torch.eye(9, dtype=F64)).requires_grad_()
    m = torch.randn(3, 9, generator=g, dtype=F64).requires_grad_()
    ours = WhitenedFactor.apply(k, torch.linalg.cholesky(k.detach()), m)
    eye = torch.eye(9, dtype=F64).expand(3, 9, 9)
    x_t = torch.linalg.solve_triangular(torch.linalg.cholesky(k), eye, upper=False).mT
    ref = torch.cat([x_t, x_t @ m.unsqueeze(-1)], dim=-1)
    torch.testing.assert_close(ours, ref)
    weights = torch.randn(ours.shape, generator=g, dtype=F64)
    d_ours = torch.autograd.grad((ours * weights).sum(), (k, m))
    d_ref = torch.autograd.grad((ref * weights).sum(), (k, m))
    # autograd's Cholesky gradient is the symmetrised one; so is ours.
    for a, b in zip(d_ours, d_ref, strict=True):
        torch.testing.assert_close(a, b)

    def symmetric_input(k_raw: Tensor, m_raw: Tensor) -> Tensor:
        k_sym = 0.5 * (k_raw + k_raw.transpose(-1, -2))
        out: Tensor = WhitenedFactor.apply(k_sym, torch.linalg.cholesky(k_sym.detach()), m_raw)
        return out

    leaves = (k.detach()[:1].clone().requires_grad_(), m.detach()[:1].clone().requires_grad_())
    assert torch.autograd.gradcheck(symmetric_input, leaves)


def test_jitter_is_raised_until_the_factorisation_succeeds_then_fails_clearly() -> None:
    torch.manual_seed(0)
    layer = SigmaPointLayer(1, 1, 8, 4, "linear", "mean_field", first=True, jitter=1e-7)
    with torch.no_grad():
        layer.inducing_points.zero_()  # eight identical inducing points: K_zz has rank one
        layer.raw_outputscale.fill_(5.0)
    factors = layer.factorise()
    assert factors.jitter > 1e-7  # retried with more jitter
    layer.jitter = -10.0  # no amount of 10x retries can make this positive definite
    with pytest.raises(NumericalError, match="not positive definite"):
        layer.factorise()


def _floor_at_inducing_points(jitter: float, dtype: torch.dtype) -> Tensor:
    """The latent variance of each GP of a Walker2d-sized first layer (17 -> 6, M = 128) at its
    own inducing points, with its variational covariance S -> 0: all the uncertainty that is
    left where the GP has been told the value exactly. ``(D, M)``."""
    torch.manual_seed(0)
    layer = SigmaPointLayer(17, 6, 128, 8, "linear", "mean_field", first=True, jitter=jitter)
    layer = layer.to(dtype)
    with torch.no_grad():
        layer.variational_stddev.fill_(1e-6)
        factors = layer.factorise()
        variances = [layer.marginals(factors, layer.inducing_points[d])[1][d] for d in range(6)]
    return torch.stack(variances)


def test_the_default_jitter_floors_a_gps_variance_below_2e_4() -> None:
    """GPyTorch adds its jitter (1e-4 for float32) to K_zz and to k(x, x); at an inducing point
    with S -> 0 the variance left is jitter * (2k + jitter) / (k + jitter), about twice the
    jitter. A jitter of 1e-2 (this project's earlier default) left a floor of ~0.02 under every
    GP, ~30 return units of std on a normalised Walker2d value head."""
    jitter = GPPOConfig().jitter
    floor = _floor_at_inducing_points(jitter, torch.float64)
    assert float(floor.max()) < 2e-4
    k = math.log(2.0)  # the initial output scale, softplus(0)
    assert torch.allclose(floor, torch.full_like(floor, jitter * (2 * k + jitter) / (k + jitter)))
    # Float32, as training runs: the same floor up to rounding, which scatters it by ~8% here
    # (the variance is a difference of two numbers ~3000 times larger).
    in_float32 = _floor_at_inducing_points(jitter, torch.float32).double()
    assert torch.allclose(in_float32, floor, atol=2.5e-5)
    assert float(_floor_at_inducing_points(1e-2, torch.float64).min()) > 1e-2


def test_objective_on_two_samples_against_a_hand_computation() -> None:
    """L = surrogate + c1 * value NLL - c2 * H + beta * KL / N, term by term with floats."""
    torch.manual_seed(3)
    config = GPPOConfig(
        num_inducing=4,
        num_sigma_points=2,
        policy_hidden=(2,),
        value_hidden=(2,),
        clip_eps=0.2,
        vf_coef=0.7,
        ent_coef=0.3,
        beta=0.5,
        target_kl=None,
    )
    model = build_modules(config, 3, 1)["model"]
    assert isinstance(model, GPActorCritic)
    model = model.to(F64)
    obs = torch.randn(2, 3, dtype=F64)
    actions = torch.tensor([[0.4], [-1.1]], dtype=F64)
    old_log_probs = torch.tensor([-1.0, -1.6], dtype=F64)
    advantages = torch.tensor([1.5, -0.8], dtype=F64)
    targets = torch.tensor([0.3, -0.2], dtype=F64)
    batch = {
        "obs": obs,
        "actions": actions,
        "log_probs": old_log_probs,
        "advantages": advantages,
        "targets": targets,
    }
    out = gppo_loss(config, model, batch, num_data=10)
    assert out is not None
    loss, terms = out

    with torch.no_grad():
        policy, value = model.both(model.factorise(), obs)
    w = policy.log_weights.exp().tolist()
    wv = value.log_weights.exp().tolist()

    def log_mix(
        weights: list[float], means: list[float], variances: list[float], y: float
    ) -> float:
        return math.log(
            sum(
                wq * math.exp(-0.5 * (y - m) ** 2 / v) / math.sqrt(2 * math.pi * v)
                for wq, m, v in zip(weights, means, variances, strict=True)
            )
        )

    surrogate, nll = 0.0, 0.0
    for i in range(2):
        logp = log_mix(
            w, policy.mean[:, i, 0].tolist(), policy.var[:, i, 0].tolist(), actions[i, 0].item()
        )
        ratio = math.exp(logp - old_log_probs[i].item())
        clipped = min(max(ratio, 0.8), 1.2)
        surrogate += -min(ratio * advantages[i].item(), clipped * advantages[i].item()) / 2
        nll += (
            -log_mix(
                wv, value.mean[:, i, 0].tolist(), value.var[:, i, 0].tolist(), targets[i].item()
            )
            / 2
        )
    kl = 0.0
    for net in (model.policy_net, model.value_net):
        for layer in net.layers:
            m = layer.variational_mean.detach().numpy()
            s2 = np.square(layer.variational_stddev.detach().numpy())
            kl += 0.5 * float(np.sum(s2 + m**2 - 1 - np.log(s2)))
    entropy = terms["entropy"].item()
    expected = surrogate + 0.7 * nll - 0.3 * entropy + 0.5 * kl / 10
    assert terms["loss/policy"].item() == pytest.approx(surrogate, rel=1e-10)
    assert terms["loss/value_nll"].item() == pytest.approx(nll, rel=1e-10)
    assert terms["kl"].item() == pytest.approx(kl, rel=1e-10)
    assert loss.item() == pytest.approx(expected, rel=1e-10)


def test_kl_counts_each_layer_once_in_the_shared_trunk() -> None:
    torch.manual_seed(0)
    model = GPActorCritic(3, 2, "shared_trunk", (2,), (), 4, 2, "mean_field", 1e-3)
    per_layer = [
        layer.kl_divergence()
        for net in (model.trunk, model.policy_head, model.value_head)
        for layer in net.layers
    ]
    assert len(per_layer) == 3
    torch.testing.assert_close(model.kl_divergence(), torch.stack(per_layer).sum())


def test_training_that_diverges_fails_naming_the_step() -> None:
    """A NaN in the parameters mid-run stops training with a clear error, never continues."""
    from gppo.algorithms import Budget, Progress, train
    from gppo.envs import EnvSpec

    def poison(progress: Progress) -> None:
        assert progress.agent is not None
        with torch.no_grad():
            next(progress.agent.policy.model.parameters()).fill_(float("nan"))  # type: ignore[attr-defined]

    overrides = {
        "rollout_steps": 16,
        "minibatch_size": 32,
        "epochs": 1,
        "num_inducing": 8,
        "num_sigma_points": 2,
    }
    with pytest.raises(NumericalError, match=r"diverged at env step \d+"):
        train("gppo", EnvSpec("Pendulum-v1", num_envs=2), 0, Budget(256), overrides, poison)


def test_evaluating_during_training_does_not_change_the_final_agent() -> None:
    """Regression: the agent's factorisation cache must follow the (flat) parameters' updates.

    Evaluating mid-run fills the cache; the final evaluation must still use the final
    parameters, so it equals the evaluation of a run that was never evaluated mid-run.
    """
    from gppo.algorithms import Budget, Progress, train
    from gppo.envs import EnvSpec
    from gppo.evaluation import evaluate

    env = EnvSpec("Pendulum-v1", num_envs=2)
    overrides = {
        "rollout_steps": 32,
        "minibatch_size": 32,
        "epochs": 2,
        "num_inducing": 8,
        "num_sigma_points": 2,
    }

    def evaluate_midway(progress: Progress) -> None:
        assert progress.agent is not None
        evaluate(progress.agent, env, 1, seed=5)

    final = []
    for callback in (None, evaluate_midway):
        _, result = train("gppo", env, 0, Budget(256), overrides, callback)
        final.append(evaluate(result.agent, env, 2, seed=7).returns)
    np.testing.assert_array_equal(final[0], final[1])
