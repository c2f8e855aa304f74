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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gppo.choices import (
    ActionMode,
    Architecture,
    CovarianceKind,
    LinearMeanInit,
    PolicyLikelihood,
)
from gppo.models.dspp import (
    LayerFactors,
    SigmaPointLayer,
    SigmaPointNetwork,
    log_mixture_weights,
)
from gppo.models.matmul_precision import ResolvedArithmetic

#: Which mixture component a sample of ``n`` inputs draws from: one per input (ours), or one for
#: all of them (the authors' code: one per vector-env step, shared by the envs).
ComponentDraw = Literal["per_input", "shared"]
_LOG_2PI = math.log(2.0 * math.pi)
NOISE_FLOOR = 1e-4


@dataclass
class Mixture:
    """A diagonal-Gaussian mixture per input: ``Q`` components over ``n`` inputs.

    Attributes:
        log_weights: ``(Q,)``.
        mean: ``(Q, n, k)`` component means.
        var: ``(Q, n, k)`` component variances, likelihood noise included.
        noise: ``(k,)`` the likelihood noise variance inside ``var`` (``None``: not known, and
            a latent-only sample cannot be drawn).
    """

    log_weights: Tensor
    mean: Tensor
    var: Tensor
    noise: Tensor | None = None

    def log_prob(self, y: Tensor) -> Tensor:
        """Exact log-density of ``y: (n, k)`` (logsumexp over components): ``(n,)``."""
        comp = -0.5 * ((y - self.mean).square() / self.var + self.var.log() + _LOG_2PI).sum(-1)
        out: Tensor = torch.logsumexp(self.log_weights.unsqueeze(-1) + comp, dim=0)
        return out

    def moments(self) -> tuple[Tensor, Tensor]:
        """Mixture mean and variance ``(n, k)`` each (seed, section 4)."""
        w = self.log_weights.exp().view(-1, 1, 1)
        mean = (w * self.mean).sum(0)
        var = (w * ((self.mean - mean).square() + self.var)).sum(0)
        return mean, var

    def entropy_lower_bound(self) -> Tensor:
        """A lower bound on the mixture's entropy, per input: ``(n,)``.

        ``H >= -sum_i w_i log sum_j w_j N(mu_i | mu_j, Sigma_i + Sigma_j)`` (Huber et al. 2008,
        from Jensen's inequality): deterministic and differentiable, which a Monte Carlo estimate
        is not. For a single Gaussian it is ``k/2 (1 - log 2)`` below the exact entropy (~0.15
        nats per action dimension); with well-separated components it approaches the exact
        ``H(weights) + sum_q w_q H(N_q)``. ``tests/test_gppo_model.py`` checks both facts and
        compares it with a Monte Carlo estimate.
        """
        diff = self.mean.unsqueeze(1) - self.mean.unsqueeze(0)  # (Q, Q, n, k)
        var = self.var.unsqueeze(1) + self.var.unsqueeze(0)
        log_n = -0.5 * (diff.square() / var + var.log() + _LOG_2PI).sum(-1)  # (Q, Q, n)
        inner = torch.logsumexp(self.log_weights.view(1, -1, 1) + log_n, dim=1)  # (Q, n)
        return -(self.log_weights.exp().unsqueeze(-1) * inner).sum(0)

    def sample(
        self,
        generator: torch.Generator | None,
        component: ComponentDraw = "per_input",
        latent_only: bool = False,
    ) -> Tensor:
        """One draw per input ``(n, k)``: a component (one per input, or one ``shared`` by all
        ``n``), then a Gaussian sample from it, with the likelihood noise (the mixture that
        :meth:`log_prob` scores) or, ``latent_only``, without it (the authors' sampler)."""
        n = self.mean.shape[1]
        idx = draw_components(self.log_weights, n, component, generator)
        rows = torch.arange(n, device=self.mean.device)
        mean, var = self.mean[idx, rows], self.var[idx, rows]
        if latent_only:
            if self.noise is None:
                raise ValueError("a latent-only sample needs the mixture's likelihood noise")
            var = var - self.noise
        return gaussian_draw(mean, var, generator)

    def cdf(self, y: Tensor) -> Tensor:
        """Mixture CDF of scalar outputs ``y: (n,)`` (``k = 1``): ``(n,)``."""
        z = (y.unsqueeze(0) - self.mean[..., 0]) / self.var[..., 0].sqrt()
        cdf: Tensor = (self.log_weights.exp().unsqueeze(-1) * torch.special.ndtr(z)).sum(0)
        return cdf


def draw_components(
    log_weights: Tensor, n: int, component: ComponentDraw, generator: torch.Generator | None
) -> Tensor:
    """``(n,)`` mixture components for ``n`` inputs, from ``log_weights: (Q,)``: one draw per
    input, or one ``shared`` by all. The only randomness of a sample before its Gaussian draw,
    so that a sample drawn component-first (:meth:`GPActorCritic.sample_policy`) uses the
    generator exactly as :meth:`Mixture.sample` does."""
    if component == "shared":
        idx = torch.multinomial(log_weights.exp(), 1, generator=generator)
        return idx.expand(n)
    probs = log_weights.exp().expand(n, log_weights.shape[0])
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


def gaussian_draw(mean: Tensor, var: Tensor, generator: torch.Generator | None) -> Tensor:
    """``mean + sqrt(var) * eps`` with ``eps ~ N(0, I)`` of ``mean``'s shape."""
    eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return mean + var.sqrt() * eps


@dataclass(frozen=True)
class Sampling:
    """How the model's mixtures are sampled when acting (rollouts, stochastic evaluation) and
    for GAE's values: which component (:data:`ComponentDraw`) and whether the likelihood noise
    is in the draw. The default draws from the very mixture that is scored."""

    component: ComponentDraw = "per_input"
    latent_only: bool = False

    def draw(self, mixture: Mixture, generator: torch.Generator | None) -> Tensor:
        """``(n, k)``: one sample per input of ``mixture``."""
        return mixture.sample(generator, self.component, self.latent_only)


#: The GPPO authors' sampler, in their rollouts and their evaluation alike: one component per
#: call, shared by all its inputs (the parallel envs of a vector step), latent variance only.
AUTHORS_SAMPLING = Sampling("shared", latent_only=True)


@dataclass
class Factors:
    """Per-forward factorisations of every layer (see :class:`gppo.models.dspp.LayerFactors`)."""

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
        linear_mean_init: hidden layers' mean init (``gppo.models.dspp.LinearMeanInit``).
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
        sampling: Sampling = Sampling(),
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
        if self.architecture == "separate":
            mean, var = self.policy_net(f.policy, obs)
            log_w = log_mixture_weights(self.raw_policy_weights)
        else:
            h_mean, h_var = self._trunk(f, obs)
            mean, var = self.policy_head.forward_from(f.policy, h_mean, h_var, 0)
            log_w = log_mixture_weights(self.raw_weights)
        noise = self.policy_noise
        return Mixture(log_w, mean, var + noise, noise)

    def value(self, f: Factors, obs: Tensor) -> Mixture:
        """The predictive value distribution (normalised units): components ``(Q, n, 1)``."""
        if self.architecture == "separate":
            mean, var = self.value_net(f.value, obs)
            log_w = log_mixture_weights(self.raw_value_weights)
        else:
            h_mean, h_var = self._trunk(f, obs)
            mean, var = self.value_head.forward_from(f.value, h_mean, h_var, 0)
            log_w = log_mixture_weights(self.raw_weights)
        noise = self.value_noise
        return Mixture(log_w, mean, var + noise, noise)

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
        return (
            Mixture(log_w, p_mean, p_var + p_noise, p_noise),
            Mixture(log_w, v_mean, v_var + v_noise, v_noise),
        )


class GPPolicy(nn.Module):
    """The acting side of a :class:`GPActorCritic`, for :class:`gppo.agent.Agent`.

    Caches the factorisations while the parameters are unchanged, so evaluation steps cost a
    few small matrix products. Unchanged means: :meth:`invalidate` was not called and no
    parameter's version counter moved. The training loop must call :meth:`invalidate` after
    each update: parameters stored as views of one flat tensor (``gppo.models.flat``) are
    updated through that tensor, and their own version counters do not move.
    """

    def __init__(self, model: GPActorCritic) -> None:
        super().__init__()
        self.model = model
        self._generation = 0
        self._cache: tuple[tuple[int, int], Factors] | None = None

    def invalidate(self) -> None:
        """Forget the cached factorisations (the parameters have changed)."""
        self._generation += 1

    def factors(self) -> Factors:
        key = (self._generation, sum(p._version for p in self.model.parameters()))
        if self._cache is None or self._cache[0] != key:
            with torch.no_grad():
                self._cache = (key, self.model.factorise())
        return self._cache[1]

    @torch.no_grad()
    def act(self, obs: Tensor, mode: ActionMode, generator: torch.Generator | None) -> Tensor:
        """Canonical actions ``(n, A)``: the mixture mean, a sample as the model samples in
        training, or a sample by the authors' sampler (:data:`AUTHORS_SAMPLING`)."""
        if mode == "mean":
            return self.model.policy_mean(self.factors(), obs)
        sampling = AUTHORS_SAMPLING if mode == "authors" else self.model.sampling
        return self.model.sample_policy(self.factors(), obs, sampling, generator)
