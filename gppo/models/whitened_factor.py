"""The whitened factor of a DSPP layer's ``K_zz``, with a hand-written backward."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


class WhitenedFactor(torch.autograd.Function):
    """``K -> [L^-T | L^-T m]`` for ``L L^T = K`` (batched ``(D, M, M)``; ``m: (D, M)``),
    differentiated in closed form.

    ``chol`` is ``L``, found beforehand without autograd (the jitter retries of
    :meth:`~gppo.models.sigma_point_layer.SigmaPointLayer.factorise`); the forward only inverts
    it. With ``X = L^-1``, ``dL = L Phi(X dK X^T)`` (``Phi``: the lower triangle with the
    diagonal halved) gives ``dX = -Phi(X dK X^T) X``, so for the gradient ``[G | g]`` of the
    output::

        d_m = X g,   A = G^T X^T + m d_m^T,   dK = -1/2 X^T (Phi(A) + Phi(A)^T) X

    (symmetrised, as ``K`` is): three ``M x M`` products, where autograd through ``cholesky``
    and ``solve_triangular`` makes several triangular solves and masks, and one node for the
    factor and the whitened mean together. ``tests/engine/test_gppo_model.py`` checks it against
    that autograd path in float64 and by central differences.

    Inputs: ``k (D, M, M)``, ``chol (D, M, M)`` (no gradient) and ``m (D, M)``. Output:
    ``(D, M, M + 1)``, ``LayerFactors.l_inv_t_alpha``.
    """

    @staticmethod
    def forward(ctx: Any, k: Tensor, chol: Tensor, m: Tensor) -> Tensor:
        eye = torch.eye(chol.shape[-1], dtype=chol.dtype, device=chol.device)
        x = torch.linalg.solve_triangular(chol, eye.expand_as(chol), upper=False)  # L^-1
        ctx.save_for_backward(x, m)
        x_t = x.transpose(-1, -2)
        return torch.cat([x_t, x_t @ m.unsqueeze(-1)], dim=-1)

    @staticmethod
    def backward(ctx: Any, d_out: Tensor) -> tuple[Tensor, None, Tensor]:
        x, m = ctx.saved_tensors
        size = x.shape[-1]
        g_t, g_alpha = d_out[..., :size], d_out[..., size:]
        d_m = (x @ g_alpha).squeeze(-1)
        a = torch.bmm(g_t.transpose(-1, -2), x.transpose(-1, -2))
        a.addcmul_(m.unsqueeze(-1), d_m.unsqueeze(-2))
        lower = a.tril(-1)
        sym = lower + lower.transpose(-1, -2) + torch.diag_embed(a.diagonal(dim1=-2, dim2=-1))
        d_k = torch.bmm(torch.bmm(x.transpose(-1, -2), sym), x).mul_(-0.5)
        return d_k, None, d_m
