"""GPPO's actor and critic: Deep Sigma-Point Processes with Gaussian likelihoods.

Two architectures:

- ``separate``: two DSPPs, as the paper (arXiv 2511.18214) describes: the policy maps
  ``obs -> hidden -> A`` and the value ``obs -> hidden -> 1``, each with its own mixture weights.
- ``shared_trunk``: one trunk layer ``obs -> hidden`` feeding a policy head (``A`` GPs) and a
  value head (one GP) that share the mixture weights, as the authors' code did.

Hidden layers have linear means, output layers constant means. Each output has a Gaussian
likelihood: per-action-dim noise for the policy (or, by option, a global noise plus a
per-dimension one, GPyTorch's rank-0 ``MultitaskGaussianLikelihood``), one noise for the value;
each noise is ``1e-4 + softplus(raw)``, GPyTorch's ``GreaterThan(1e-4)``. The action
distribution is the ``Q``-component mixture of the paper's DSPP predictive *with* the likelihood
noise: it is what is scored and regularised, and by default what is sampled, so that
log-probabilities and samples agree; the authors' code samples the latent part only
(:meth:`Mixture.sample`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gppo.choices import (
    Architecture,
    CovarianceKind,
    LinearMeanInit,
    PolicyLikelihood,
)
from gppo.models.dspp import SigmaPointNetwork, log_mixture_weights
from gppo.models.layer_factors import LayerFactors
from gppo.models.matmul_precision import ResolvedArithmetic
from gppo.models.mixture import (
    DEFAULT_SAMPLING,
    Mixture,
    Sampling,
    draw_components,
    gaussian_draw,
)
from gppo.models.sigma_point_layer import SigmaPointLayer

NOISE_FLOOR = 1e-4
#: Which output of the model: the action distribution or the value distribution.
Side = Literal["policy", "value"]


@dataclass
class Factors:
    """Per-forward factorisations of every layer
    (:class:`~gppo.models.layer_factors.LayerFactors`), by network."""

    policy: list[LayerFactors]
    value: list[LayerFactors]
    trunk: list[LayerFactors]


def _network(
    widths: Sequence[int],
    m: int,
    q: int,
    cov: CovarianceKind,
    jitter: float,
    linear_mean_init: LinearMeanInit,
    reads_inputs: bool = True,
    output: bool = True,
) -> SigmaPointNetwork:
    """Layers ``widths[0] -> ... -> widths[-1]``: linear means, except a constant mean on the
    last layer of an ``output`` network."""
    n = len(widths) - 1
    layers = [
        SigmaPointLayer(
            widths[i],
            widths[i + 1],
            m,
            q,
            mean="constant" if output and i == n - 1 else "linear",
            covariance=cov,
            first=reads_inputs and i == 0,
            jitter=jitter,
            linear_mean_init=linear_mean_init,
        )
        for i in range(n)
    ]
    return SigmaPointNetwork(layers, reads_inputs)


class GPActorCritic(nn.Module):
    """The GPPO model: policy and value DSPPs (or one trunk and two heads).

    Args:
        obs_dim, act_dim: sizes of observations and actions.
        architecture: ``separate`` or ``shared_trunk``.
        policy_hidden, value_hidden: hidden widths (``shared_trunk`` uses ``policy_hidden``
            for the trunk and ignores ``value_hidden``).
        num_inducing: ``M``; num_sigma_points: ``Q``.
        covariance: ``mean_field`` or ``full`` variational covariance.
        jitter: Cholesky jitter (GPyTorch's jitter_val).
        linear_mean_init: hidden layers' mean init (``gppo.choices.LinearMeanInit``).
        policy_likelihood: the policy's noise model (:data:`PolicyLikelihood`).
        sampling: how acting samples the mixtures (:class:`Sampling`).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        architecture: Architecture,
        policy_hidden: Sequence[int],
        value_hidden: Sequence[int],
        num_inducing: int,
        num_sigma_points: int,
        covariance: CovarianceKind,
        jitter: float,
        linear_mean_init: LinearMeanInit = "scaled",
        policy_likelihood: PolicyLikelihood = "per_dimension",
        sampling: Sampling = DEFAULT_SAMPLING,
    ) -> None:
        super().__init__()
        self.architecture, self.act_dim, self.sampling = architecture, act_dim, sampling
        m, q, init = num_inducing, num_sigma_points, linear_mean_init
        if architecture == "separate":
            self.policy_net = _network(
                [obs_dim, *policy_hidden, act_dim], m, q, covariance, jitter, init
            )
            self.value_net = _network([obs_dim, *value_hidden, 1], m, q, covariance, jitter, init)
            self.raw_policy_weights = nn.Parameter(torch.randn(q))
            self.raw_value_weights = nn.Parameter(torch.randn(q))
        else:
            if not policy_hidden:
                raise ValueError("shared_trunk needs at least one hidden (trunk) layer")
            width = policy_hidden[-1]
            self.trunk = _network(
                [obs_dim, *policy_hidden], m, q, covariance, jitter, init, output=False
            )
            self.policy_head = _network([width, act_dim], m, q, covariance, jitter, init, False)
            self.value_head = _network([width, 1], m, q, covariance, jitter, init, False)
            self.raw_weights = nn.Parameter(torch.randn(q))
        self.raw_policy_noise = nn.Parameter(torch.zeros(act_dim))
        if policy_likelihood == "multitask":
            self.raw_policy_global_noise = nn.Parameter(torch.zeros(1))
        self.raw_value_noise = nn.Parameter(torch.zeros(1))

    def _layers(self) -> list[SigmaPointLayer]:
        return [m for m in self.modules() if isinstance(m, SigmaPointLayer)]

    @property
    def gradient_products(self) -> ResolvedArithmetic:
        """The arithmetic of every layer's large backward products (all layers share it:
        :meth:`set_gradient_products` is the one way to change it)."""
        return self._layers()[0].gradient_products

    def set_gradient_products(self, choice: ResolvedArithmetic) -> None:
        """Use ``choice`` in every layer's backward (``gppo.models.matmul_precision``)."""
        for layer in self._layers():
            layer.gradient_products = choice

    @property
    def policy_noise(self) -> Tensor:
        """``(A,)`` likelihood noise variances of the policy outputs (a multitask likelihood's
        global noise added to each)."""
        noise = NOISE_FLOOR + F.softplus(self.raw_policy_noise)
        if hasattr(self, "raw_policy_global_noise"):
            noise = noise + (NOISE_FLOOR + F.softplus(self.raw_policy_global_noise))
        return noise

    @property
    def value_noise(self) -> Tensor:
        """``(1,)`` likelihood noise variance of the value output."""
        return NOISE_FLOOR + F.softplus(self.raw_value_noise)

    def factorise(self, policy: bool = True, value: bool = True) -> Factors:
        """Factorise every layer once (under ``no_grad`` for a frozen rollout cache).

        ``policy=False`` or ``value=False`` leaves that side's factors empty (a value-only step
        needs no policy factors); a shared trunk is factorised whenever either side is.
        """
        if self.architecture == "separate":
            return Factors(
                self.policy_net.factorise() if policy else [],
                self.value_net.factorise() if value else [],
                [],
            )
        return Factors(
            self.policy_head.factorise() if policy else [],
            self.value_head.factorise() if value else [],
            self.trunk.factorise() if policy or value else [],
        )

    def _value_only_parts(self) -> list[SigmaPointNetwork]:
        """The networks that shape the value and nothing else (not a shared trunk)."""
        return [self.value_net if self.architecture == "separate" else self.value_head]

    def parameter_split(self) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
        """``(policy_side, value_only)``: the parameters a value-only step must leave alone
        (everything the policy depends on: its layers, a shared trunk, shared or policy mixture
        weights, the policy noise) and the rest (the value's own layers, weights and noise)."""
        value_ids = {id(p) for part in self._value_only_parts() for p in part.parameters()}
        value_ids.add(id(self.raw_value_noise))
        if self.architecture == "separate":
            value_ids.add(id(self.raw_value_weights))
        params = [p for p in self.parameters() if p.requires_grad]
        return (
            [p for p in params if id(p) not in value_ids],
            [p for p in params if id(p) in value_ids],
        )

    def kl_divergence(self) -> Tensor:
        """Sum of every layer's KL, each counted once (as GPyTorch's deep-GP strategy sums its
        layers')."""
        nets = (
            [self.policy_net, self.value_net]
            if self.architecture == "separate"
            else [self.trunk, self.policy_head, self.value_head]
        )
        return torch.stack([net.kl_divergence() for net in nets]).sum()

    def value_kl_divergence(self) -> Tensor:
        """The KL of the value-only layers (the part of :meth:`kl_divergence` that a value-only
        step can change)."""
        return torch.stack([net.kl_divergence() for net in self._value_only_parts()]).sum()

    def _trunk(self, f: Factors, obs: Tensor) -> tuple[Tensor, Tensor]:
        mean, var = self.trunk.first_layer(f.trunk, obs)
        if len(self.trunk.layers) > 1:
            mean, var = self.trunk.forward_from(f.trunk, mean, var, 1)
        return mean, var

    def policy(self, f: Factors, obs: Tensor) -> Mixture:
        """The action distribution for ``obs: (n, obs_dim)``: components ``(Q, n, A)``."""
        return self._output("policy", f, obs)

    def value(self, f: Factors, obs: Tensor) -> Mixture:
        """The predictive value distribution (normalised units): components ``(Q, n, 1)``."""
        return self._output("value", f, obs)

    def _output(self, side: Side, f: Factors, obs: Tensor) -> Mixture:
        """:meth:`policy` or :meth:`value`: ``side``'s network (or the trunk and ``side``'s
        head) on ``obs: (n, obs_dim)``, its mixture weights and its likelihood noise."""
        factors = f.policy if side == "policy" else f.value
        if self.architecture == "separate":
            net = self.policy_net if side == "policy" else self.value_net
            mean, var = net(factors, obs)
            raw = self.raw_policy_weights if side == "policy" else self.raw_value_weights
            log_w = log_mixture_weights(raw)
        else:
            h_mean, h_var = self._trunk(f, obs)
            head = self.policy_head if side == "policy" else self.value_head
            mean, var = head.forward_from(factors, h_mean, h_var, 0)
            log_w = log_mixture_weights(self.raw_weights)
        return _noisy(log_w, mean, var, self.policy_noise if side == "policy" else self.value_noise)

    def policy_mean(self, f: Factors, obs: Tensor) -> Tensor:
        """The action mixture's mean ``(n, A)``: :meth:`policy`'s ``moments()[0]`` without the
        output layer's variances, which it does not need."""
        if self.architecture == "separate":
            mean, var = self.policy_net.first_layer(f.policy, obs)
            means = self.policy_net.means_from(f.policy, mean, var, 1)
            log_w = log_mixture_weights(self.raw_policy_weights)
        else:
            h_mean, h_var = self._trunk(f, obs)
            means = self.policy_head.means_from(f.policy, h_mean, h_var, 0)
            log_w = log_mixture_weights(self.raw_weights)
        return (log_w.exp().view(-1, 1, 1) * means).sum(0)

    def sample_policy(
        self, f: Factors, obs: Tensor, sampling: Sampling, generator: torch.Generator | None
    ) -> Tensor:
        """One action per input ``(n, A)``, drawn as ``sampling.draw(self.policy(f, obs))``
        draws it, from the same generator draws, but component first: each input is carried
        through the layers after the first along its drawn component only, ``1 / Q`` of the
        work of the whole mixture (acting needs no log-density)."""
        n = obs.shape[0]
        if self.architecture == "separate":
            log_w = log_mixture_weights(self.raw_policy_weights)
            idx = draw_components(log_w, n, sampling.component, generator)
            mean, var = self.policy_net.first_layer(f.policy, obs)
            mean, var = self.policy_net.along_components(f.policy, mean, var, 1, idx)
        else:
            log_w = log_mixture_weights(self.raw_weights)
            idx = draw_components(log_w, n, sampling.component, generator)
            mean, var = self.trunk.first_layer(f.trunk, obs)
            mean, var = self.trunk.along_components(f.trunk, mean, var, 1, idx)
            mean, var = self.policy_head.along_components(f.policy, mean, var, 0, idx)
        if not sampling.latent_only:
            var = var + self.policy_noise
        return gaussian_draw(mean, var, generator)

    def both(self, f: Factors, obs: Tensor) -> tuple[Mixture, Mixture]:
        """Policy and value together, evaluating a shared trunk once."""
        if self.architecture == "separate":
            return self.policy(f, obs), self.value(f, obs)
        h_mean, h_var = self._trunk(f, obs)
        log_w = log_mixture_weights(self.raw_weights)
        p_mean, p_var = self.policy_head.forward_from(f.policy, h_mean, h_var, 0)
        v_mean, v_var = self.value_head.forward_from(f.value, h_mean, h_var, 0)
        p_noise, v_noise = self.policy_noise, self.value_noise
        return _noisy(log_w, p_mean, p_var, p_noise), _noisy(log_w, v_mean, v_var, v_noise)


def _noisy(log_weights: Tensor, mean: Tensor, var: Tensor, noise: Tensor) -> Mixture:
    """The mixture of latent components ``mean, var: (Q, n, k)`` with the likelihood noise
    ``noise: (k,)`` added to each component's variance."""
    return Mixture(log_weights, mean, var + noise, noise)
