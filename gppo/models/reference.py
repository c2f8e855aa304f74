"""GPyTorch's stock DSPP, built with the parameters of one of our models.

This is the reference that our marginal-only DSPP (``gppo.models.dspp``) must equal: the
equivalence test (``tests/engine/test_dspp.py``) and the speed benchmark
(``benchmarks/gppo_speed.py``) build it from a
:class:`~gppo.models.gp_actor_critic.GPActorCritic` (``separate``: :class:`ReferenceActorCritic`;
``shared_trunk``: :class:`ReferenceSharedTrunk`), copy every parameter, and compare.
:class:`AuthorsReference` is GPPO's whole objective assembled as the GPPO authors' code assembles
it (``tests/engine/test_authors_equivalence.py`` holds ``preset: authors`` to it). Nothing in
training uses it.
"""

from __future__ import annotations

from typing import Any

import gpytorch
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
from torch import Tensor, nn

from gppo.models.dspp import SigmaPointNetwork
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.sigma_point_layer import SigmaPointLayer


class ReferenceLayer(DSPPLayer):  # type: ignore[misc]  # gpytorch ships no types
    """A GPyTorch ``DSPPLayer`` holding a copy of one :class:`SigmaPointLayer`'s parameters.

    ``squeeze`` builds a single-output layer without the output batch dimension (GPyTorch's
    ``output_dims=None``), as the value head of a DSPP is usually written.
    """

    def __init__(self, ours: SigmaPointLayer, num_sigma_points: int, squeeze: bool) -> None:
        d, D, M = ours.in_dim, ours.out_dim, ours.num_inducing
        batch = torch.Size([]) if squeeze else torch.Size([D])
        shape = (M, d) if squeeze else (D, M, d)
        dist_cls = (
            MeanFieldVariationalDistribution
            if ours.covariance_kind == "mean_field"
            else CholeskyVariationalDistribution
        )
        dtype = ours.inducing_points.dtype
        strategy = VariationalStrategy(
            self,
            torch.zeros(shape, dtype=dtype),
            dist_cls(M, batch_shape=batch),
            learn_inducing_locations=True,
            jitter_val=ours.jitter,
        )
        super().__init__(strategy, d, None if squeeze else D, num_quad_sites=num_sigma_points)
        self.mean_module = (
            LinearMean(d, batch_shape=batch)
            if ours.mean_kind == "linear"
            else ConstantMean(batch_shape=batch)
        )
        self.covar_module = ScaleKernel(
            RBFKernel(ard_num_dims=d, batch_shape=batch), batch_shape=batch
        )
        self.to(dtype)
        # Our parameters are copied in below; GPyTorch must not re-initialise q(u) on first use.
        self.variational_strategy.variational_params_initialized.fill_(1)
        self.ours = [ours]  # a list, so that it is not registered as a submodule
        with torch.no_grad():
            for name, param in self.parameter_pairs().items():
                param.copy_(getattr(ours, name).reshape(param.shape))

    def forward(self, x: Tensor) -> MultivariateNormal:
        return MultivariateNormal(self.mean_module(x), self.covar_module(x))

    def parameter_pairs(self) -> dict[str, nn.Parameter]:
        """GPyTorch's parameters under our parameter names."""
        ours = self.ours[0]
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
        return pairs


class ReferenceNetwork(DSPP):  # type: ignore[misc]  # gpytorch ships no types
    """A two-layer GPyTorch DSPP equal to one of our :class:`SigmaPointNetwork` s."""

    def __init__(self, ours: SigmaPointNetwork, raw_weights: Tensor, squeeze_output: bool) -> None:
        if len(ours.layers) != 2:
            raise ValueError("the reference is built for two-layer DSPPs")
        q = raw_weights.shape[0]
        super().__init__(q)
        self.first = ReferenceLayer(ours.layer(0), q, squeeze=False)
        self.second = ReferenceLayer(ours.layer(1), q, squeeze=squeeze_output)
        self.to(raw_weights.dtype)
        with torch.no_grad():
            self.raw_quad_weights.copy_(raw_weights)

    def forward(self, x: Tensor) -> Any:
        return self.second(self.first(x))


class ReferenceActorCritic(nn.Module):
    """GPyTorch DSPPs and likelihoods equal to a ``separate`` :class:`GPActorCritic`."""

    def __init__(self, model: GPActorCritic) -> None:
        super().__init__()
        if model.architecture != "separate":
            raise ValueError("the reference is built for the separate architecture")
        dtype = model.raw_policy_noise.dtype
        self.policy = ReferenceNetwork(model.policy_net, model.raw_policy_weights, False)
        self.value = ReferenceNetwork(model.value_net, model.raw_value_weights, True)
        self.policy_likelihood = gpytorch.likelihoods.MultitaskGaussianLikelihood(
            num_tasks=model.act_dim, rank=0, has_global_noise=False
        ).to(dtype)
        self.value_likelihood = gpytorch.likelihoods.GaussianLikelihood().to(dtype)
        with torch.no_grad():
            self.policy_likelihood.raw_task_noises.copy_(model.raw_policy_noise)
            self.value_likelihood.noise_covar.raw_noise.copy_(model.raw_value_noise)

    def loss(
        self, obs: Tensor, actions: Tensor, targets: Tensor, num_data: int, beta: float
    ) -> Tensor:
        """Sum of the two DeepPredictiveLogLikelihoods (policy on ``actions (n, A)``, value on
        ``targets (n,)``): mean mixture log-likelihoods minus ``beta * KL / num_data``."""
        mll = gpytorch.mlls.DeepPredictiveLogLikelihood
        pol = mll(self.policy_likelihood, self.policy, num_data=num_data, beta=beta)
        val = mll(self.value_likelihood, self.value, num_data=num_data, beta=beta)
        return pol(self.policy(obs), actions) + val(self.value(obs), targets)  # type: ignore[no-any-return]


class ReferenceSharedTrunk(DSPP):  # type: ignore[misc]  # gpytorch ships no types
    """GPyTorch layers equal to a ``shared_trunk`` :class:`GPActorCritic`: one trunk layer whose
    output both heads read, one set of quadrature weights, and the two likelihoods."""

    def __init__(self, model: GPActorCritic) -> None:
        if model.architecture != "shared_trunk" or len(model.trunk.layers) != 1:
            raise ValueError("the reference is built for a one-layer shared trunk")
        q = model.raw_weights.shape[0]
        super().__init__(q)
        dtype = model.raw_weights.dtype
        self.trunk = ReferenceLayer(model.trunk.layer(0), q, squeeze=False)
        self.policy_head = ReferenceLayer(model.policy_head.layer(0), q, squeeze=False)
        self.value_head = ReferenceLayer(model.value_head.layer(0), q, squeeze=True)
        self.policy_likelihood = gpytorch.likelihoods.MultitaskGaussianLikelihood(
            num_tasks=model.act_dim, rank=0, has_global_noise=False
        ).to(dtype)
        self.value_likelihood = gpytorch.likelihoods.GaussianLikelihood().to(dtype)
        self.to(dtype)
        with torch.no_grad():
            self.raw_quad_weights.copy_(model.raw_weights)
            self.policy_likelihood.raw_task_noises.copy_(model.raw_policy_noise)
            self.value_likelihood.noise_covar.raw_noise.copy_(model.raw_value_noise)

    def forward(self, x: Tensor) -> Any:
        hidden = self.trunk(x)
        return self.policy_head(hidden), self.value_head(hidden)

    def loss(
        self, obs: Tensor, actions: Tensor, targets: Tensor, num_data: int, beta: float
    ) -> Tensor:
        """Mean mixture log-likelihoods of ``actions (n, A)`` and ``targets (n,)`` (GPyTorch's
        DeepPredictiveLogLikelihood term with the shared weights) minus ``beta * KL / num_data``,
        the KL of the three layers each counted once."""
        policy, value = self(obs)
        mll = gpytorch.mlls.DeepPredictiveLogLikelihood
        n = obs.shape[0]
        log_lik = (
            mll(self.policy_likelihood, self, num_data=num_data)._log_likelihood_term(
                policy, actions
            )
            + mll(self.value_likelihood, self, num_data=num_data)._log_likelihood_term(
                value, targets
            )
        ) / n
        kl = sum(
            layer.variational_strategy.kl_divergence().sum()
            for layer in (self.trunk, self.policy_head, self.value_head)
        )
        return log_lik - beta * kl / num_data  # type: ignore[no-any-return]


class _SurrogateLogLikelihood(gpytorch.mlls.DeepPredictiveLogLikelihood):  # type: ignore[misc]  # gpytorch ships no types
    """GPyTorch's DeepPredictiveLogLikelihood with PPO's clipped surrogate as its likelihood
    term: what GPyTorch's ``forward`` divides by the minibatch's size and from which it takes
    ``beta * KL / num_data`` of the whole model (every layer once)."""

    def _log_likelihood_term(
        self, approximate_dist_f: Any, target: Tensor, **kwargs: Any
    ) -> Tensor:
        log_probs = mixture_log_prob(self.likelihood, self.model, approximate_dist_f, target)
        old_log_probs: Tensor = kwargs["old_log_probs"]
        ratio = (log_probs - old_log_probs).exp()
        advantages: Tensor = kwargs["advantages"]
        eps: float = kwargs["clip_eps"]
        clipped = ratio.clamp(1.0 - eps, 1.0 + eps) * advantages
        return torch.min(ratio * advantages, clipped).sum()


def mixture_log_prob(likelihood: Any, model: Any, dist: Any, target: Tensor) -> Tensor:
    """``(n,)`` the DSPP mixture's log-density of ``target`` with the likelihood's noise, as
    GPyTorch's DeepPredictiveLogLikelihood computes it per datum."""
    base = likelihood.log_marginal(target, dist)  # (Q, n)
    return (model.quad_weights.unsqueeze(-1) + base).logsumexp(dim=0)  # type: ignore[no-any-return]


class AuthorsReference(ReferenceSharedTrunk):
    """The GPPO authors' model and objective, from GPyTorch's public API, holding the
    parameters of a ``shared_trunk`` :class:`GPActorCritic`.

    One DSPP (a trunk layer read by a policy head and a value head, one set of quadrature
    weights), a rank-0 ``MultitaskGaussianLikelihood`` with its global noise for the policy, a
    ``GaussianLikelihood`` for the value, both objectives GPyTorch ``DeepPredictiveLogLikelihood``
    s with ``num_data`` the nominal minibatch size, each taking the whole model's KL. A model
    without a global policy noise leaves GPyTorch's initial one in place (and differs).
    """

    def __init__(self, model: GPActorCritic) -> None:
        super().__init__(model)
        dtype = model.raw_weights.dtype
        self.policy_likelihood = gpytorch.likelihoods.MultitaskGaussianLikelihood(
            num_tasks=model.act_dim, rank=0
        ).to(dtype)
        with torch.no_grad():
            self.policy_likelihood.raw_task_noises.copy_(model.raw_policy_noise)
            if hasattr(model, "raw_policy_global_noise"):
                self.policy_likelihood.raw_noise.copy_(model.raw_policy_global_noise)

    def policy_log_prob(self, obs: Tensor, actions: Tensor) -> Tensor:
        """``(n,)`` log pi(actions | obs) with the likelihood noise."""
        policy, _ = self(obs)
        return mixture_log_prob(self.policy_likelihood, self, policy, actions)

    def objective(
        self,
        batch: dict[str, Tensor],
        minibatch_size: int,
        beta: float,
        clip_eps: float,
        vf_coef: float,
        ent_coef: float,
    ) -> dict[str, Tensor]:
        """The loss to minimise, ``-L_pi - vf_coef * L_v - ent_coef * H``, and its parts.

        ``L_pi`` and ``L_v`` are GPyTorch DeepPredictiveLogLikelihoods (the clipped surrogate's
        and the value mixture's mean over the minibatch, less ``beta * KL / minibatch_size``
        each); ``H`` is the sampled entropy, minus the mean log-probability of the minibatch's
        actions. ``batch`` as in ``gppo.algorithms.gppo.gppo_loss``.
        """
        policy, value = self(batch["obs"])
        policy_mll = _SurrogateLogLikelihood(
            self.policy_likelihood, self, num_data=minibatch_size, beta=beta
        )
        value_mll = gpytorch.mlls.DeepPredictiveLogLikelihood(
            self.value_likelihood, self, num_data=minibatch_size, beta=beta
        )
        log_probs = mixture_log_prob(self.policy_likelihood, self, policy, batch["actions"])
        value_log_lik = mixture_log_prob(self.value_likelihood, self, value, batch["targets"])
        policy_obj = policy_mll(
            policy,
            batch["actions"],
            old_log_probs=batch["log_probs"],
            advantages=batch["advantages"],
            clip_eps=clip_eps,
        )
        value_obj = value_mll(value, batch["targets"])
        entropy = -log_probs.mean()
        return {
            "loss": -policy_obj - vf_coef * value_obj - ent_coef * entropy,
            "log_probs": log_probs,
            "value_nll": -value_log_lik.mean(),
            "kl": self.variational_strategy.kl_divergence(),
        }


def authors_sample(dist: Any, quad_weights: Tensor, generator: torch.Generator) -> Tensor:
    """``(n, k)`` one draw for ``n`` inputs as the authors' sampler makes it from a DSPP output
    ``dist`` (``(Q, n, k)`` or ``(Q, n)``): one quadrature component for all ``n``, then the
    component's latent mean plus its latent std times a standard normal (no likelihood noise)."""
    idx = int(torch.multinomial(quad_weights.exp(), 1, generator=generator))
    mean, var = dist.mean[idx], dist.variance[idx]
    if mean.dim() == 1:
        mean, var = mean.unsqueeze(-1), var.unsqueeze(-1)
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
    return mean + var.sqrt() * noise  # type: ignore[no-any-return]
