"""Our marginal-only DSPP against GPyTorch's reference ``gpytorch.models.deep_gps.dspp``.

Both are built with the same parameters in float64 (``gppo.models.reference`` copies ours into
GPyTorch); per-component means and variances, the DeepPredictiveLogLikelihood-style loss (mixture
log-likelihoods and KL) and its gradients with respect to every parameter must agree to tight
tolerance. The cached (no-grad) rollout path must agree with the training path.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch

from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.gp_policy import GPPolicy
from gppo.models.mixture import AUTHORS_SAMPLING, Mixture, Sampling
from gppo.models.reference import ReferenceActorCritic, ReferenceSharedTrunk

F64 = torch.float64
JITTER = 1e-4
OBS, ACT, HIDDEN, M, Q = 5, 3, 3, 16, 4


def _model(covariance: str, jitter: float = JITTER) -> GPActorCritic:
    torch.manual_seed(0)
    model = GPActorCritic(OBS, ACT, "separate", (HIDDEN,), (HIDDEN,), M, Q, covariance, jitter)  # type: ignore[arg-type]
    model = model.to(F64)
    with torch.no_grad():  # move away from the initial values so that every term matters
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
        for net in (model.policy_net, model.value_net):
            for i in range(2):
                layer = net.layer(i)
                layer.inducing_points.normal_(0.0, 1.0)
                if layer.covariance_kind == "full":
                    noise = 0.05 * torch.randn(layer.out_dim, M, M, dtype=F64).tril()
                    layer.chol_variational_covar.copy_(torch.eye(M, dtype=F64) * 0.7 + noise)
    return model


def _both_losses(model: GPActorCritic, ref: Any) -> tuple[Any, ...]:
    """Our GPPO loss and GPyTorch's on one random batch (40 inputs standing for 500 data,
    beta 0.5), each backpropagated: ``(x, our policy, our value, our loss, its loss)``."""
    ref.train()
    n, num_data, beta = 40, 500, 0.5
    x = torch.randn(n, OBS, dtype=F64)
    actions, targets = torch.randn(n, ACT, dtype=F64), torch.randn(n, dtype=F64)
    pol, val = model.both(model.factorise(), x)
    ours_loss = (
        pol.log_prob(actions).mean()
        + val.log_prob(targets.unsqueeze(-1)).mean()
        - beta * model.kl_divergence() / num_data
    )
    ours_loss.backward()
    ref_loss = ref.loss(x, actions, targets, num_data, beta)
    ref_loss.backward()
    return x, pol, val, ours_loss, ref_loss


@pytest.mark.parametrize("covariance", ["mean_field", "full"])
def test_components_loss_and_gradients_match_gpytorch(covariance: str) -> None:
    model = _model(covariance)
    ref = ReferenceActorCritic(model)
    x, pol, val, ours_loss, ref_loss = _both_losses(model, ref)

    out_pol, out_val = ref.policy(x), ref.value(x)
    torch.testing.assert_close(pol.mean, out_pol.mean)
    torch.testing.assert_close(pol.var - model.policy_noise.detach(), out_pol.variance)
    torch.testing.assert_close(val.mean.squeeze(-1), out_val.mean)
    torch.testing.assert_close(val.var.squeeze(-1) - model.value_noise.detach(), out_val.variance)
    torch.testing.assert_close(ours_loss, ref_loss, rtol=1e-10, atol=1e-10)

    for ours_net, ref_net in ((model.policy_net, ref.policy), (model.value_net, ref.value)):
        for i, ref_layer in enumerate((ref_net.first, ref_net.second)):
            ours_layer = ours_net.layer(i)
            for name, ref_param in ref_layer.parameter_pairs().items():
                ours_grad = getattr(ours_layer, name).grad
                ref_grad = ref_param.grad.reshape(ours_grad.shape)
                if name == "chol_variational_covar":  # only the lower triangle is a parameter
                    ours_grad, ref_grad = ours_grad.tril(), ref_grad.tril()
                torch.testing.assert_close(ours_grad, ref_grad, rtol=1e-8, atol=1e-10, msg=name)
    torch.testing.assert_close(model.raw_policy_weights.grad, ref.policy.raw_quad_weights.grad)
    torch.testing.assert_close(model.raw_value_weights.grad, ref.value.raw_quad_weights.grad)
    torch.testing.assert_close(
        model.raw_policy_noise.grad, ref.policy_likelihood.raw_task_noises.grad
    )
    torch.testing.assert_close(
        model.raw_value_noise.grad, ref.value_likelihood.noise_covar.raw_noise.grad
    )


def test_a_different_jitter_is_detected() -> None:
    """The comparison is sensitive: the same model with twice the jitter does not match."""
    ref = ReferenceActorCritic(_model("mean_field"))
    other = _model("mean_field", jitter=2 * JITTER)
    x = torch.randn(10, OBS, dtype=F64)
    with torch.no_grad():
        variance = ref.policy(x).variance
        ours = other.policy(other.factorise(), x).var - other.policy_noise
    assert not torch.allclose(ours, variance, rtol=1e-8, atol=1e-10)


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
    torch.testing.assert_close(policy.act(x, "mean", None), pol.moments()[0].detach())
    first = policy.factors()
    assert policy.factors() is first  # unchanged parameters: the cache is kept
    with torch.no_grad():
        next(model.parameters()).add_(0.1)
    assert policy.factors() is not first  # an in-place update invalidates it


@pytest.mark.parametrize("architecture", ["separate", "shared_trunk"])
@pytest.mark.parametrize("hidden", [(HIDDEN,), (HIDDEN, 3)])
def test_acting_component_first_draws_what_the_whole_mixture_draws(
    architecture: str, hidden: tuple[int, ...]
) -> None:
    """The acting path carries each input along its drawn component only; from the same
    generator state it must draw the very action that sampling the whole mixture draws, for
    both component draws, with and without the likelihood noise, at any depth."""
    torch.manual_seed(2)
    model = GPActorCritic(OBS, ACT, architecture, hidden, (4,), M, Q, "mean_field", 1e-3)  # type: ignore[arg-type]
    x = torch.randn(9, OBS)
    with torch.no_grad():
        factors = model.factorise()
        mixture = model.policy(factors, x)
        for sampling in (Sampling(), Sampling("shared"), AUTHORS_SAMPLING):
            whole = sampling.draw(mixture, torch.Generator().manual_seed(5))
            first = model.sample_policy(factors, x, sampling, torch.Generator().manual_seed(5))
            torch.testing.assert_close(first, whole)
        torch.testing.assert_close(model.policy_mean(factors, x), mixture.moments()[0])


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


def test_shared_trunk_components_loss_and_gradients_match_gpytorch() -> None:
    """The authors' architecture: one trunk layer read by both heads, shared mixture weights."""
    torch.manual_seed(1)
    model = GPActorCritic(OBS, ACT, "shared_trunk", (HIDDEN,), (), M, Q, "mean_field", JITTER)
    model = model.to(F64)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
        for net in (model.trunk, model.policy_head, model.value_head):
            net.layer(0).inducing_points.normal_(0.0, 1.0)
    ref = ReferenceSharedTrunk(model)
    x, pol, val, ours_loss, ref_loss = _both_losses(model, ref)

    with torch.no_grad():
        out_pol, out_val = ref(x)
    torch.testing.assert_close(pol.mean, out_pol.mean)
    torch.testing.assert_close(pol.var - model.policy_noise.detach(), out_pol.variance)
    torch.testing.assert_close(val.mean.squeeze(-1), out_val.mean)
    torch.testing.assert_close(val.var.squeeze(-1) - model.value_noise.detach(), out_val.variance)
    torch.testing.assert_close(ours_loss, ref_loss, rtol=1e-10, atol=1e-10)
    for ours_net, ref_layer in (
        (model.trunk, ref.trunk),
        (model.policy_head, ref.policy_head),
        (model.value_head, ref.value_head),
    ):
        for name, ref_param in ref_layer.parameter_pairs().items():
            ours_grad = getattr(ours_net.layer(0), name).grad
            ref_grad = ref_param.grad.reshape(ours_grad.shape)
            torch.testing.assert_close(ours_grad, ref_grad, rtol=1e-8, atol=1e-10, msg=name)
    torch.testing.assert_close(model.raw_weights.grad, ref.raw_quad_weights.grad)
    torch.testing.assert_close(
        model.raw_policy_noise.grad, ref.policy_likelihood.raw_task_noises.grad
    )
    torch.testing.assert_close(
        model.raw_value_noise.grad, ref.value_likelihood.noise_covar.raw_noise.grad
    )
