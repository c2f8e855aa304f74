"""Our marginal-only DSPP against GPyTorch's reference ``gpytorch.models.deep_gps.dspp``.

Both are built with the same parameters in float64; per-component means and variances, the
mixture log-likelihood, the KL and the gradients of a DeepPredictiveLogLikelihood-style loss
must agree to tight tolerance. The cached (no-grad) rollout path must agree with the training
path.
"""

from __future__ import annotations

from typing import Any

import gpytorch
import pytest
import torch
from gpytorch.distributions import MultivariateNormal
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.means import ConstantMean, LinearMean
from gpytorch.models.deep_gps.dspp import DSPP, DSPPLayer
from gpytorch.variational import (
    CholeskyVariationalDistribution,
    MeanFieldVariationalDistribution,
    VariationalStrategy,
)

from gppo.models.dspp import SigmaPointLayer
from gppo.models.gp_actor_critic import GPActorCritic, GPPolicy, Mixture

F64 = torch.float64
JITTER = 1e-4
OBS, ACT, HIDDEN, M, Q = 5, 3, 3, 16, 4


class RefLayer(DSPPLayer):  # type: ignore[misc]  # gpytorch is untyped
    """GPyTorch's DSPP layer with the parameters our SigmaPointLayer holds."""

    def __init__(self, ours: SigmaPointLayer, squeeze: bool) -> None:
        d, D = ours.in_dim, ours.out_dim
        batch = torch.Size([]) if squeeze else torch.Size([D])
        shape = (M, d) if squeeze else (D, M, d)
        dist_cls = (MeanFieldVariationalDistribution if ours.covariance_kind == "mean_field"
                    else CholeskyVariationalDistribution)
        strategy = VariationalStrategy(self, torch.zeros(shape, dtype=F64), dist_cls(M, batch_shape=batch),
                                       learn_inducing_locations=True, jitter_val=JITTER)
        super().__init__(strategy, d, None if squeeze else D, num_quad_sites=Q)
        self.mean_module = (LinearMean(d, batch_shape=batch) if ours.mean_kind == "linear"
                            else ConstantMean(batch_shape=batch))
        self.covar_module = ScaleKernel(RBFKernel(ard_num_dims=d, batch_shape=batch), batch_shape=batch)
        self.to(F64)
        self.variational_strategy.variational_params_initialized.fill_(1)
        self.copy_from(ours, squeeze)

    def forward(self, x: torch.Tensor) -> MultivariateNormal:
        return MultivariateNormal(self.mean_module(x), self.covar_module(x))

    @torch.no_grad()
    def copy_from(self, ours: SigmaPointLayer, squeeze: bool) -> None:
        def put(dst: torch.Tensor, src: torch.Tensor) -> None:
            dst.copy_(src.reshape(dst.shape))

        vs = self.variational_strategy
        put(vs.inducing_points, ours.inducing_points)
        put(self.covar_module.base_kernel.raw_lengthscale, ours.raw_lengthscale)
        put(self.covar_module.raw_outputscale, ours.raw_outputscale)
        if ours.mean_kind == "linear":
            put(self.mean_module.weights, ours.mean_weight)
            put(self.mean_module.bias, ours.mean_bias)
        else:
            put(self.mean_module.raw_constant, ours.mean_constant)
        dist = vs._variational_distribution
        put(dist.variational_mean, ours.variational_mean)
        if ours.covariance_kind == "mean_field":
            put(dist._variational_stddev, ours.variational_stddev)
        else:
            put(dist.chol_variational_covar, ours.chol_variational_covar.tril())
        if not ours.first:
            put(self.quad_sites, ours.sigma_points)

    def grads_like(self, ours: SigmaPointLayer) -> dict[str, torch.Tensor]:
        """GPyTorch's gradients under our parameter names and shapes."""
        vs = self.variational_strategy
        dist = vs._variational_distribution
        pairs: dict[str, Any] = {
            "inducing_points": vs.inducing_points,
            "raw_lengthscale": self.covar_module.base_kernel.raw_lengthscale,
            "raw_outputscale": self.covar_module.raw_outputscale,
            "variational_mean": dist.variational_mean,
        }
        if ours.mean_kind == "linear":
            pairs |= {"mean_weight": self.mean_module.weights, "mean_bias": self.mean_module.bias}
        else:
            pairs["mean_constant"] = self.mean_module.raw_constant
        if ours.covariance_kind == "mean_field":
            pairs["variational_stddev"] = dist._variational_stddev
        else:
            pairs["chol_variational_covar"] = dist.chol_variational_covar
        if not ours.first:
            pairs["sigma_points"] = self.quad_sites
        return {k: v.grad.reshape(getattr(ours, k).shape) for k, v in pairs.items()}


class RefNet(DSPP):  # type: ignore[misc]
    def __init__(self, first: RefLayer, second: RefLayer, raw_weights: torch.Tensor) -> None:
        super().__init__(Q)
        self.first, self.second = first, second
        self.to(F64)
        with torch.no_grad():
            self.raw_quad_weights.copy_(raw_weights)

    def forward(self, x: torch.Tensor) -> Any:
        return self.second(self.first(x))


def _model(covariance: str) -> GPActorCritic:
    torch.manual_seed(0)
    model = GPActorCritic(OBS, ACT, "separate", (HIDDEN,), (HIDDEN,), M, Q, covariance, JITTER)  # type: ignore[arg-type]
    model = model.to(F64)
    with torch.no_grad():  # move away from the initial values so every term matters
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
        for net in (model.policy_net, model.value_net):
            for layer in net.layers:
                layer.inducing_points.normal_(0.0, 1.0)
                if layer.covariance_kind == "full":
                    layer.chol_variational_covar.copy_(
                        torch.eye(M, dtype=F64) * 0.7 + 0.05 * torch.randn(layer.out_dim, M, M, dtype=F64).tril())
    return model


@pytest.mark.parametrize("covariance", ["mean_field", "full"])
def test_components_loss_and_gradients_match_gpytorch(covariance: str) -> None:
    model = _model(covariance)
    pl, vl = [model.policy_net.layer(i) for i in (0, 1)], [model.value_net.layer(i) for i in (0, 1)]
    ref_pol = RefNet(RefLayer(pl[0], False), RefLayer(pl[1], False), model.raw_policy_weights)
    ref_val = RefNet(RefLayer(vl[0], False), RefLayer(vl[1], True), model.raw_value_weights)
    pol_lik = gpytorch.likelihoods.MultitaskGaussianLikelihood(num_tasks=ACT, rank=0, has_global_noise=False).to(F64)
    val_lik = gpytorch.likelihoods.GaussianLikelihood().to(F64)
    with torch.no_grad():
        pol_lik.raw_task_noises.copy_(model.raw_policy_noise)
        val_lik.noise_covar.raw_noise.copy_(model.raw_value_noise)
    for module in (ref_pol, ref_val, pol_lik, val_lik):
        module.train()

    n, num_data, beta = 40, 500, 0.5
    x = torch.randn(n, OBS, dtype=F64)
    actions, targets = torch.randn(n, ACT, dtype=F64), torch.randn(n, dtype=F64)

    # Our side.
    factors = model.factorise()
    pol, val = model.both(factors, x)
    ours_loss = (pol.log_prob(actions).mean() + val.log_prob(targets.unsqueeze(-1)).mean()
                 - beta * model.kl_divergence() / num_data)
    ours_loss.backward()

    # GPyTorch's side: DeepPredictiveLogLikelihood on each DSPP.
    out_pol, out_val = ref_pol(x), ref_val(x)
    torch.testing.assert_close(pol.mean, out_pol.mean)
    torch.testing.assert_close(pol.var - model.policy_noise.detach(), out_pol.variance)
    torch.testing.assert_close(val.mean.squeeze(-1), out_val.mean)
    torch.testing.assert_close(val.var.squeeze(-1) - model.value_noise.detach(), out_val.variance)
    mll_pol = gpytorch.mlls.DeepPredictiveLogLikelihood(pol_lik, ref_pol, num_data=num_data, beta=beta)
    mll_val = gpytorch.mlls.DeepPredictiveLogLikelihood(val_lik, ref_val, num_data=num_data, beta=beta)
    ref_loss = mll_pol(out_pol, actions) + mll_val(out_val, targets)
    ref_loss.backward()
    torch.testing.assert_close(ours_loss, ref_loss, rtol=1e-10, atol=1e-10)

    for ours_layer, ref_layer in [(pl[0], ref_pol.first), (pl[1], ref_pol.second),
                                  (vl[0], ref_val.first), (vl[1], ref_val.second)]:
        for name, ref_grad in ref_layer.grads_like(ours_layer).items():
            ours_grad = getattr(ours_layer, name).grad
            if name == "chol_variational_covar":  # only the lower triangle is a parameter
                ours_grad, ref_grad = ours_grad.tril(), ref_grad.tril()
            torch.testing.assert_close(ours_grad, ref_grad, rtol=1e-8, atol=1e-10, msg=name)
    torch.testing.assert_close(model.raw_policy_weights.grad, ref_pol.raw_quad_weights.grad)
    torch.testing.assert_close(model.raw_value_weights.grad, ref_val.raw_quad_weights.grad)
    torch.testing.assert_close(model.raw_policy_noise.grad, pol_lik.raw_task_noises.grad)
    torch.testing.assert_close(model.raw_value_noise.grad, val_lik.noise_covar.raw_noise.grad)


@pytest.mark.parametrize("architecture", ["separate", "shared_trunk"])
def test_cached_rollout_path_matches_training_path(architecture: str) -> None:
    torch.manual_seed(1)
    model = GPActorCritic(OBS, ACT, architecture, (HIDDEN,), (4,), M, Q, "mean_field", 1e-3)  # type: ignore[arg-type]
    x = torch.randn(9, OBS)
    pol, val = model.both(model.factorise(), x)  # training path, with autograd
    with torch.no_grad():
        cached = model.factorise()
    for _ in range(2):  # the cache is reused across steps
        pol_c, val_c = model.both(cached, x)
        torch.testing.assert_close(pol_c.mean, pol.mean.detach())
        torch.testing.assert_close(pol_c.var, pol.var.detach())
        torch.testing.assert_close(val_c.mean, val.mean.detach())
    policy = GPPolicy(model)
    torch.testing.assert_close(policy.act(x, True, None), pol.moments()[0].detach())
    first = policy.factors()
    assert policy.factors() is first  # unchanged parameters: the cache is kept
    with torch.no_grad():
        next(model.parameters()).add_(0.1)
    assert policy.factors() is not first  # an in-place update invalidates it


def test_mixture_sampling_draws_a_component_per_input() -> None:
    """Two far-apart components with equal weight: each input picks its own."""
    n = 4000
    mean = torch.stack([torch.full((n, 1), -10.0), torch.full((n, 1), 10.0)])
    mixture = Mixture(torch.log(torch.tensor([0.5, 0.5])), mean, torch.full((2, n, 1), 0.01))
    draws = mixture.sample(torch.Generator().manual_seed(0)).squeeze(-1)
    positive = (draws > 0).float()
    assert 0.45 < positive.mean().item() < 0.55
    # Not one component shared by all inputs (the authors' code drew one per step).
    assert 0 < positive.sum().item() < n
