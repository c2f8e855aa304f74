"""The ``Q``-component diagonal-Gaussian mixture a DSPP predicts, and how it is sampled.

GPPO's action and value distributions are such mixtures (``gppo.models.gp_actor_critic``):
:class:`Mixture` scores, summarises and samples one; :class:`Sampling` says how acting samples
it (which component, and whether the likelihood noise is in the draw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

#: Which mixture component a sample of ``n`` inputs draws from: one per input (ours), or one for
#: all of them (the authors' code: one per vector-env step, shared by the envs).
ComponentDraw = Literal["per_input", "shared"]
_LOG_2PI = math.log(2.0 * math.pi)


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
        """Mixture mean and variance ``(n, k)`` each: ``sum_q w_q mu_q`` and
        ``sum_q w_q ((mu_q - mean)^2 + var_q)`` (the law of total variance)."""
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
        ``H(weights) + sum_q w_q H(N_q)``. ``tests/engine/test_gppo_model.py`` checks both facts and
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
    so that a sample drawn component-first
    (:meth:`gppo.models.gp_actor_critic.GPActorCritic.sample_policy`) uses the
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

#: Ours: a component per input and the likelihood noise in the draw, a sample of the very
#: mixture that is scored.
DEFAULT_SAMPLING = Sampling()
