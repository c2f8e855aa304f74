"""Deep Sigma-Point Processes (Jankowiak et al. 2020) with a marginal-only forward pass.

A DSPP is a chain of :class:`~gppo.models.sigma_point_layer.SigmaPointLayer` s, each ``D``
independent sparse variational GPs. Why not GPyTorch's own forward: it builds the joint
``(M + n) x (M + n)`` kernel for every sigma point and output, factorises ``K_zz`` per sigma
point and evaluates the first layer ``Q`` times; a Walker2d-sized minibatch costs about 3x ours
on a CPU (docs/design.md). Only marginals are ever needed, so here each layer

- factorises its ``K_zz + jitter I`` once per forward (``SigmaPointLayer.factorise``) and
  shares that across sigma points and inputs,
- computes, for inputs ``X``, only ``mean = mu(X) + K_xz L^-T m`` and
  ``var = k(x, x) + jitter + sum_m A_m^2 (S_mm - 1)`` with ``A = L^-1 K_zx`` (mean-field,
  ``gppo.models.kernel_marginals``; the full case uses ``||C^T A||^2 - ||A||^2``), never an
  ``n x n`` matrix,
- and the network evaluates the first layer once, not ``Q`` times.

Sigma points (GPyTorch's "quadrature sites"): layer ``l > 1`` feeds its GPs, for component
``q``, with ``mu_{l-1,q} + sigma_{l-1,q} * xi_{l,q}``; the output is the ``Q``-component mixture
``sum_q w_q N(y | mu_q, sigma_q^2)`` with learned ``log w = raw - logsumexp(raw)``.

When parameters are frozen (rollouts), ``SigmaPointLayer.factorise`` under ``no_grad`` gives
a cache of everything that depends only on parameters, so a step costs a kernel row and two
small matrix products per layer.

The pieces live in modules named after them: ``layer_factors``, ``rbf_kernel``,
``kernel_marginals``, ``whitened_factor``, ``sigma_point_layer``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from gppo.models.layer_factors import LayerFactors
from gppo.models.sigma_point_layer import SigmaPointLayer


class SigmaPointNetwork(nn.Module):
    """A chain of :class:`SigmaPointLayer` s whose output is a ``Q``-component mixture.

    With ``reads_inputs=True`` the first layer reads deterministic inputs; a head on top of a
    shared trunk (``reads_inputs=False``) starts from the trunk's marginals instead.
    """

    def __init__(self, layers: list[SigmaPointLayer], reads_inputs: bool = True) -> None:
        super().__init__()
        firsts = [layer.first for layer in layers]
        if firsts != [reads_inputs] + [False] * (len(layers) - 1):
            raise ValueError("only the first layer of a DSPP reads deterministic inputs")
        self.layers = nn.ModuleList(layers)

    def layer(self, i: int) -> SigmaPointLayer:
        """Layer ``i``, typed."""
        layer = self.layers[i]
        assert isinstance(layer, SigmaPointLayer)
        return layer

    def factorise(self) -> list[LayerFactors]:
        """Every layer's :meth:`SigmaPointLayer.factorise`, in order."""
        return [self.layer(i).factorise() for i in range(len(self.layers))]

    def kl_divergence(self) -> Tensor:
        """The layers' KL divergences summed: a scalar."""
        return torch.stack([self.layer(i).kl_divergence() for i in range(len(self.layers))]).sum()

    def forward_from(
        self,
        factors: list[LayerFactors],
        mean: Tensor,
        var: Tensor,
        start: int,
        stop: int | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Propagate marginals ``(n, d)`` or ``(Q, n, d)`` through layers ``start, ...`` (up to
        ``stop``, exclusive; default: all).

        Returns:
            ``(Q, n, D_out)`` component means and variances (no likelihood noise).
        """
        for i in range(start, len(self.layers) if stop is None else stop):
            layer = self.layer(i)
            x = layer.sigma_inputs(mean, var)  # (Q, n, d)
            q, n = x.shape[0], x.shape[1]
            m, v = layer.marginals(factors[i], x.reshape(q * n, -1))
            mean, var = m.t().reshape(q, n, -1), v.t().reshape(q, n, -1)
        return mean, var

    def means_from(
        self, factors: list[LayerFactors], mean: Tensor, var: Tensor, start: int
    ) -> Tensor:
        """As :meth:`forward_from`, but only the last layer's component means ``(Q, n, D_out)``:
        the last layer skips its variances (``start`` must be a non-first layer)."""
        last = len(self.layers) - 1
        if start < last:
            mean, var = self.forward_from(factors, mean, var, start, stop=last)
        layer = self.layer(last)
        x = layer.sigma_inputs(mean, var)
        q, n = x.shape[0], x.shape[1]
        return layer.means(factors[last], x.reshape(q * n, -1)).t().reshape(q, n, -1)

    def along_components(
        self, factors: list[LayerFactors], mean: Tensor, var: Tensor, start: int, idx: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Propagate marginals ``(n, d)`` through layers ``start, ...`` along one mixture
        component per input, ``idx: (n,)``: input ``i`` is fed, at every layer, the sigma
        point ``xi_{idx_i}``, as component ``idx_i`` of :meth:`forward_from` is.

        Returns:
            ``(n, D_out)`` means and variances: row ``i`` equals component ``idx_i`` of
            :meth:`forward_from`'s output (up to rounding), for ``1 / Q`` of its work.
        """
        for i in range(start, len(self.layers)):
            layer = self.layer(i)
            x = mean + var.sqrt() * layer.sigma_points[idx]  # (n, d)
            m, v = layer.marginals(factors[i], x)
            mean, var = m.t(), v.t()
        return mean, var

    def first_layer(self, factors: list[LayerFactors], x: Tensor) -> tuple[Tensor, Tensor]:
        """The first layer on inputs ``(n, d_in)``, evaluated once: ``(n, D_1)`` each."""
        m, v = self.layer(0).marginals(factors[0], x)
        return m.t(), v.t()

    def forward(self, factors: list[LayerFactors], x: Tensor) -> tuple[Tensor, Tensor]:
        """``(n, d_in)`` inputs -> ``(Q, n, D_out)`` component means and variances."""
        mean, var = self.first_layer(factors, x)
        return self.forward_from(factors, mean, var, 1)


def log_mixture_weights(raw: Tensor) -> Tensor:
    """``(Q,)`` log mixture weights from unconstrained ``raw`` (GPyTorch's ``quad_weights``)."""
    return raw - raw.logsumexp(-1)
