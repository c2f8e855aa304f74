"""What one forward of a DSPP layer needs of its parameters, computed once and shared.

A layer's :meth:`~gppo.models.sigma_point_layer.SigmaPointLayer.factorise` builds it; every
sigma point and input of that forward reads it, and a rollout, whose parameters are frozen,
reads the same one at every step.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass
class LayerFactors:
    """What one forward needs of a layer's parameters, computed once and shared.

    Shapes: ``D`` GPs, ``M`` inducing points, ``d`` input dims.

    Attributes:
        z_aug: ``(D, d + 2, M)`` the columns ``[z / l, 1, log s - |z / l|^2 / 2]`` per inducing
            point: ``log k(x, z) = [x / l, -|x / l|^2 / 2, 1] . z_aug``
            (:func:`gppo.models.rbf_kernel.augmented_inputs`).
        inv_lengthscale: ``(D, 1, d)``.
        prior_var: ``(D, 1)`` ``k(x, x) + jitter``, the same for every input (RBF).
        l_inv_t_alpha: ``(D, M, M + 1)`` ``[L^-T | alpha]`` with ``L L^T = K_zz + jitter I``
            and ``alpha = L^-T m``: the mean is ``mu(x) + K_xz alpha``, and ``a = L^-1 K_zx``
            the whitened kernel of the variance.
        var_weights: ``(D, M, 1)`` ``S_mm - 1`` (mean-field) or ``None`` (full).
        chol_s: ``(D, M, M)`` ``C`` with ``S = C C^T`` (full) or ``None``.
        jitter: the jitter that was added (after any retries).
    """

    z_aug: Tensor
    inv_lengthscale: Tensor
    prior_var: Tensor
    l_inv_t_alpha: Tensor
    var_weights: Tensor | None
    chol_s: Tensor | None
    jitter: float
