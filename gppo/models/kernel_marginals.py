"""A DSPP layer's mean-field predictive marginals, with a hand-written backward.

:class:`KernelMarginals` is the autograd node that training uses; :func:`kernel_marginals` is
its forward alone, which acting calls without an autograd node's overhead.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from gppo.models.matmul_precision import products_in
from gppo.models.rbf_kernel import kernel

#: Rows per block of :func:`_weighted_square_sums`.
ROW_BLOCK = 512


class KernelMarginals(torch.autograd.Function):
    """The mean-field marginal updates of a layer, with a hand-written backward.

    Forward, for ``D`` GPs at ``N`` inputs (``M`` inducing points)::

        k            = exp(x_aug @ z_aug)       (D, N, M)       K_xz, floored (log_floor)
        [a_t | mean] = k @ [l_inv_t | alpha]    (D, N, M + 1)   a_t = (L^-1 K_zx)^T, K_xz alpha
        var          = a_t^2 @ c                (D, N)          sum_m A_m^2 (S_mm - 1)

    Backward, with ``h = [a_t * d_var | d_mean]`` (in the forward's buffer)::

        [P | d_alpha] = k^T h                       (D, M, M + 1)
        d_l_inv_t = P * 2 c^T,   d_c = sum_rows(l_inv_t * P)
        d_k       = h @ [2 c * l_inv_t^T ; alpha^T] (D, N, M)
        d_log_k   = d_k * k,   d_x_aug = d_log_k z_aug^T,   d_z_aug = x_aug^T d_log_k

    Three ``(N, M) x (M, M + 1)``-sized products. The mean and ``d_alpha`` ride along as one
    more column of them and ``d_mean alpha^T`` as one more row, which costs nothing measurable,
    where a matrix-vector product over the ``(D, N, M)`` kernel costs a whole pass; ``d_c``
    comes from the ``(M, M)`` product ``P`` already made, and the ``2 c`` scaling is folded
    into the small matrices. (Writing the variance as one quadratic form ``k^T W k``,
    ``W = L^-T (S - I) L^-1``, would save a product, since ``k W`` is also the kernel's
    gradient; but it evaluates a sum of terms of order ``1 / jitter`` that cancel to order one:
    with long lengthscales and the default jitter its float32 variance is off by 1e-2
    (measured), against 1e-5 here. ``tests/engine/test_matmul_precision.py`` holds the float32 path
    to float64 there.) ``tests/engine/test_dspp.py`` checks the result against GPyTorch,
    ``tests/engine/test_gppo_model.py`` against autograd.

    Inputs: ``x_aug (D, N, d + 2)``, ``z_aug (D, d + 2, M)``, ``l_inv_t_alpha (D, M, M + 1)``
    and ``c (D, M, 1)`` (``LayerFactors.var_weights``); ``bf16_gradients`` rounds the
    backward's two large products' inputs to bfloat16 (``gppo.models.matmul_precision``).
    Outputs: ``mean (D, N)`` and ``var (D, N)``, the updates to the prior mean and variance.
    """

    @staticmethod
    def forward(
        ctx: Any,
        x_aug: Tensor,
        z_aug: Tensor,
        l_inv_t_alpha: Tensor,
        c: Tensor,
        bf16_gradients: bool = False,
    ) -> tuple[Tensor, Tensor]:
        bf16 = bf16_gradients and x_aug.dtype == torch.float32
        ctx.arithmetic = "bfloat16" if bf16 else "float32"
        mean, var, k, a_t_mean = kernel_marginals(x_aug, z_aug, l_inv_t_alpha, c)
        ctx.save_for_backward(x_aug, z_aug, l_inv_t_alpha, c, k, a_t_mean)
        return mean, var

    @staticmethod
    def backward(
        ctx: Any, d_mean: Tensor, d_var: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, None]:
        x_aug, z_aug, l_inv_t_alpha, c, k, a_t_mean = ctx.saved_tensors
        m = k.shape[-1]
        l_inv_t, alpha = l_inv_t_alpha[..., :m], l_inv_t_alpha[..., m:]
        # a_t and the mean are not needed again, so h takes their memory: a fresh (D, N, M)
        # buffer costs page faults worth a whole pass. A second backward through the same
        # graph therefore raises PyTorch's in-place error (never returns wrong gradients).
        h = a_t_mean
        h[..., :m].mul_(d_var.unsqueeze(-1))
        h[..., m].copy_(d_mean)
        two_c = 2.0 * c
        small = torch.cat([two_c * l_inv_t.transpose(-1, -2), alpha.transpose(-1, -2)], dim=-2)
        with products_in(ctx.arithmetic):
            p_alpha = torch.bmm(k.transpose(-1, -2), h)  # (D, M, M + 1)
            d_k = torch.bmm(h, small)  # (D, N, M)
        p, d_alpha = p_alpha[..., :m], p_alpha[..., m:]
        d_l_inv_t_alpha = torch.cat([p * two_c.transpose(-1, -2), d_alpha], dim=-1)
        d_c = (l_inv_t * p).sum(-2).unsqueeze(-1)
        d_log_k = d_k.mul_(k)
        d_x_aug = torch.bmm(d_log_k, z_aug.transpose(-1, -2))
        d_z_aug = torch.bmm(x_aug.transpose(-1, -2), d_log_k)
        return d_x_aug, d_z_aug, d_l_inv_t_alpha, d_c, None


def kernel_marginals(
    x_aug: Tensor, z_aug: Tensor, l_inv_t_alpha: Tensor, c: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:class:`KernelMarginals`' forward: ``(mean, var, k, [a_t | mean])``, ``(D, N)``,
    ``(D, N)``, ``(D, N, M)`` and ``(D, N, M + 1)``."""
    k = kernel(x_aug, z_aug)
    a_t_mean = torch.bmm(k, l_inv_t_alpha)
    m = k.shape[-1]
    var = _weighted_square_sums(a_t_mean[..., :m], c.transpose(-1, -2))
    # A copy, not a view: the backward overwrites a_t_mean's buffer.
    return a_t_mean[..., m].clone(), var, k, a_t_mean


def _weighted_square_sums(a: Tensor, c: Tensor) -> Tensor:
    """``sum_m a_nm^2 c_m``: ``a (D, N, M)``, ``c (D, 1, M)`` -> ``(D, N)``, in blocks of rows:
    a whole ``(D, N, M)`` temporary would be written to fresh memory and read back."""
    out = torch.empty(a.shape[:-1], dtype=a.dtype, device=a.device)
    for start in range(0, a.shape[1], ROW_BLOCK):
        rows = a[:, start : start + ROW_BLOCK]
        torch.linalg.vecdot(rows * c, rows, out=out[:, start : start + ROW_BLOCK])
    return out
