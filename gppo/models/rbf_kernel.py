"""A DSPP layer's RBF-ARD kernel ``k(x, z) = s exp(-|x / l - z / l|^2 / 2)``, evaluated as the
exponential of one batched product (:func:`augmented_inputs` meets ``LayerFactors.z_aug``)
whose argument is floored first (:func:`log_floor`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from gppo.models.layer_factors import LayerFactors


def log_floor(dtype: torch.dtype) -> float:
    """The log-kernel's floor: just above the log of ``dtype``'s smallest normal number.

    On x86 CPUs PyTorch's vectorised ``exp`` leaves its fast path for arguments whose result
    is below the smallest normal number (about -87.3 in float32) and runs 10-25x slower there
    (``benchmarks/gppo_speed.py``); in 348 dimensions (Humanoid-v5) most of a layer's kernel
    lies there. Flooring the argument first changes no kernel value by more than ~1e-38
    (float32) or ~1e-307 (float64): the kernel is that small or smaller either way.
    """
    return math.log(torch.finfo(dtype).tiny) + 0.5


def augmented_inputs(factors: LayerFactors, x: Tensor) -> Tensor:
    """``(B, d) -> (D, B, d + 2)`` the rows ``[x / l, -|x / l|^2 / 2, 1]`` that meet
    ``factors.z_aug`` in the log-kernel."""
    xs = x.unsqueeze(0) * factors.inv_lengthscale  # (D, B, d)
    # log k(x, z) = [x, -|x|^2/2, 1] . [z, 1, log s - |z|^2/2]: one batched matmul builds
    # the (D, B, M) log-kernel, the largest tensor of the forward pass. (Moving 1 / l^2 to
    # z, so that the inputs [x, 1] are shared by all GPs and a first layer's need no
    # gradient, saves a product at Humanoid-v5 sizes but computes the lengthscales'
    # gradient as a difference of three large sums: 5x its float32 error, measured.)
    ones = torch.ones_like(xs[..., :1])
    return torch.cat([xs, -0.5 * xs.square().sum(-1, keepdim=True), ones], dim=-1)


def kernel(x_aug: Tensor, z_aug: Tensor) -> Tensor:
    """``K_xz = exp(x_aug @ z_aug)``, ``(D, B, M)``, its argument floored at :func:`log_floor`.

    Args:
        x_aug: ``(D, B, d + 2)`` (:func:`augmented_inputs`).
        z_aug: ``(D, d + 2, M)`` (``LayerFactors.z_aug``).
    """
    return torch.bmm(x_aug, z_aug).clamp_min_(log_floor(x_aug.dtype)).exp_()
