"""One layer of a Deep Sigma-Point Process: ``D`` independent sparse variational GPs.

Each GP reads ``d``-dimensional inputs through ``M`` learned inducing inputs, an RBF-ARD kernel
with an output scale (``gppo.models.rbf_kernel``), a linear (hidden layers) or constant (output
layers) mean, and a whitened variational distribution ``q(u) = N(m, S)`` (mean-field
``S = diag(s^2)`` or full ``S = C C^T``). The parameters and their constraints (softplus) are
those of GPyTorch's ``DSPPLayer`` with ``VariationalStrategy``, so that
``tests/engine/test_dspp.py`` can copy them into GPyTorch and compare.

:meth:`SigmaPointLayer.factorise` factorises ``K_zz + jitter I`` once per forward
(:class:`~gppo.models.layer_factors.LayerFactors`); :meth:`SigmaPointLayer.marginals` then
computes only the predictive means and variances at the inputs, never an ``n x n`` matrix.
"""

from __future__ import annotations

import logging
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gppo.choices import CovarianceKind, LinearMeanInit
from gppo.errors import NumericalError
from gppo.models.kernel_marginals import KernelMarginals, kernel_marginals
from gppo.models.layer_factors import LayerFactors
from gppo.models.matmul_precision import ResolvedArithmetic
from gppo.models.rbf_kernel import augmented_inputs, kernel, log_floor
from gppo.models.whitened_factor import WhitenedFactor

#: The DSPP's logger, by the name that its jitter retries are listened for under
#: (``benchmarks/gppo_jitter.py``).
log = logging.getLogger("gppo.models.dspp")

MeanKind = Literal["linear", "constant"]


class SigmaPointLayer(nn.Module):
    """``out_dim`` independent GPs on ``in_dim`` inputs: one layer of a DSPP.

    Args:
        in_dim, out_dim: input dims ``d`` and number of GPs ``D``.
        num_inducing: ``M`` inducing inputs per GP (learned locations).
        num_sigma_points: ``Q``; layers after the first hold ``Q`` sigma points ``xi (Q, d)``.
        mean: ``linear`` (hidden layers) or ``constant`` (output layers).
        covariance: the variational covariance: ``mean_field`` or ``full``.
        first: whether the layer reads deterministic inputs (no sigma points).
        jitter: added to the diagonals of ``K_zz`` and ``k(x, x)``, as GPyTorch's jitter_val.
        linear_mean_init: a linear mean's initial weights (:data:`LinearMeanInit`).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        num_inducing: int,
        num_sigma_points: int,
        mean: MeanKind,
        covariance: CovarianceKind,
        first: bool,
        jitter: float,
        linear_mean_init: LinearMeanInit = "scaled",
    ) -> None:
        super().__init__()
        self.in_dim, self.out_dim, self.num_inducing = in_dim, out_dim, num_inducing
        self.mean_kind, self.covariance_kind, self.first, self.jitter = (
            mean,
            covariance,
            first,
            jitter,
        )
        D, M, d = out_dim, num_inducing, in_dim
        self.inducing_points = nn.Parameter(torch.randn(D, M, d))
        # GPyTorch's defaults: raw 0 under softplus, i.e. length-scale and output scale log 2.
        self.raw_lengthscale = nn.Parameter(torch.zeros(D, 1, d))
        self.raw_outputscale = nn.Parameter(torch.zeros(D))
        if mean == "linear" and linear_mean_init == "gpytorch":
            self.mean_weight = nn.Parameter(torch.randn(D, d))
            self.mean_bias = nn.Parameter(torch.randn(D))
        elif mean == "linear":
            self.mean_weight = nn.Parameter(torch.randn(D, d) / d**0.5)
            self.mean_bias = nn.Parameter(torch.zeros(D))
        else:
            self.mean_constant = nn.Parameter(torch.zeros(D))
        # q(u) starts at the whitened prior N(0, I), the mean nudged as GPyTorch does.
        self.variational_mean = nn.Parameter(1e-3 * torch.randn(D, M))
        if covariance == "mean_field":
            self.variational_stddev = nn.Parameter(torch.ones(D, M))
        else:
            self.chol_variational_covar = nn.Parameter(torch.eye(M).repeat(D, 1, 1))
        if not first:
            self.sigma_points = nn.Parameter(torch.randn(num_sigma_points, d))
        # The arithmetic of the backward's large products (gppo.models.matmul_precision); a
        # forward is float32 (or the parameters' dtype) whatever this says.
        self.gradient_products: ResolvedArithmetic = "float32"

    @property
    def lengthscale(self) -> Tensor:
        """``(D, 1, d)``."""
        return F.softplus(self.raw_lengthscale)

    @property
    def outputscale(self) -> Tensor:
        """``(D,)``."""
        return F.softplus(self.raw_outputscale)

    def variational_covariance_diag(self) -> Tensor:
        """``(D, M)`` the diagonal of ``S``."""
        if self.covariance_kind == "mean_field":
            return self.variational_stddev.abs().clamp_min(1e-8).square()
        return self.chol_variational_covar.tril().square().sum(-1)

    def kl_divergence(self) -> Tensor:
        """``sum_D KL(q(u) || N(0, I))`` in whitened coordinates: a scalar."""
        m = self.variational_mean
        if self.covariance_kind == "mean_field":
            var = self.variational_stddev.abs().clamp_min(1e-8).square()
            trace, logdet = var.sum(-1), var.log().sum(-1)
        else:
            chol = self.chol_variational_covar.tril()
            trace = chol.square().sum((-1, -2))
            logdet = 2.0 * chol.diagonal(dim1=-2, dim2=-1).abs().clamp_min(1e-8).log().sum(-1)
        return 0.5 * (trace + m.square().sum(-1) - self.num_inducing - logdet).sum()

    def factorise(self) -> LayerFactors:
        """Factorise ``K_zz + jitter I`` once; retry with 10x the jitter (up to 1000x) if needed.

        Raises:
            NumericalError: still not positive definite after the retries.
        """
        inv_ls = 1.0 / self.lengthscale
        z = self.inducing_points * inv_ls
        z_sqnorm = z.square().sum(-1)
        scale = self.outputscale.view(-1, 1, 1)
        sq = z_sqnorm.unsqueeze(-1) + z_sqnorm.unsqueeze(-2) - 2.0 * z @ z.transpose(-1, -2)
        k_zz = scale * torch.exp((-0.5 * sq).clamp(log_floor(sq.dtype), 0.0))
        eye = torch.eye(self.num_inducing, dtype=k_zz.dtype, device=k_zz.device)
        jitter = self.jitter
        for _ in range(4):
            # The factor is found without autograd: WhitenedFactor differentiates through it
            # in closed form from L^-1 alone.
            chol, info = torch.linalg.cholesky_ex(k_zz.detach() + jitter * eye)
            if not bool(info.any()):
                break
            log.warning(
                "K_zz not positive definite with jitter %.1e; retrying with %.1e",
                jitter,
                10 * jitter,
            )
            jitter *= 10.0
        else:
            raise NumericalError(
                f"K_zz of a {self.in_dim}->{self.out_dim} DSPP layer is not positive definite "
                f"even with jitter {jitter / 10:.1e}"
            )
        l_inv_t_alpha = WhitenedFactor.apply(k_zz, chol, self.variational_mean)  # type: ignore[no-untyped-call]  # torch stubs
        if self.covariance_kind == "mean_field":
            var_weights, chol_s = (self.variational_covariance_diag() - 1.0).unsqueeze(-1), None
        else:
            var_weights, chol_s = None, self.chol_variational_covar.tril()
        # Built once per factorisation, not per forward: the rollout's steps reuse it.
        log_k_bias = self.outputscale.log().view(-1, 1) - 0.5 * z_sqnorm  # (D, M)
        z_aug = torch.cat(
            [z, torch.ones_like(z[..., :1]), log_k_bias.unsqueeze(-1)], dim=-1
        ).transpose(-1, -2)
        prior_var = self.outputscale.view(-1, 1) + jitter
        return LayerFactors(z_aug, inv_ls, prior_var, l_inv_t_alpha, var_weights, chol_s, jitter)

    def prior_mean(self, x: Tensor) -> Tensor:
        """``mu(x)``: ``(B, d) -> (D, B)``."""
        if self.mean_kind == "linear":
            return (x @ self.mean_weight.t()).t() + self.mean_bias.unsqueeze(-1)
        return self.mean_constant.unsqueeze(-1).expand(-1, x.shape[0])

    def marginals(self, factors: LayerFactors, x: Tensor) -> tuple[Tensor, Tensor]:
        """Predictive means and variances of every GP at inputs ``x: (B, d)``: ``(D, B)`` each."""
        x_aug = augmented_inputs(factors, x)
        z_aug, l_inv_t_alpha, c = factors.z_aug, factors.l_inv_t_alpha, factors.var_weights
        if c is None:  # full covariance: autograd, ||C^T a||^2 - ||a||^2
            assert factors.chol_s is not None
            k = kernel(x_aug, z_aug)
            a_t_mean = torch.bmm(k, l_inv_t_alpha)
            a_t, mean_update = a_t_mean[..., : self.num_inducing], a_t_mean[..., -1]
            var_update = (a_t @ factors.chol_s).square().sum(-1) - a_t.square().sum(-1)
        elif torch.is_grad_enabled():
            mean_update, var_update = KernelMarginals.apply(  # type: ignore[no-untyped-call]  # torch stubs
                x_aug, z_aug, l_inv_t_alpha, c, self.gradient_products == "bfloat16"
            )
        else:  # acting: the same arithmetic without an autograd node's overhead
            mean_update, var_update, _, _ = kernel_marginals(x_aug, z_aug, l_inv_t_alpha, c)
        return self.prior_mean(x) + mean_update, factors.prior_var + var_update

    def means(self, factors: LayerFactors, x: Tensor) -> Tensor:
        """Predictive means alone at inputs ``x: (B, d)``: ``(D, B)``, without the ``(B, M) x
        (M, M)`` product that the variances need (a mixture's mean needs no output variance)."""
        k = kernel(augmented_inputs(factors, x), factors.z_aug)
        alpha = factors.l_inv_t_alpha[..., self.num_inducing :]  # (D, M, 1)
        return self.prior_mean(x) + torch.bmm(k, alpha).squeeze(-1)

    def sigma_inputs(self, mean: Tensor, var: Tensor) -> Tensor:
        """Inputs of this (non-first) layer from the previous layer's marginals.

        Args:
            mean, var: ``(n, d)`` (after the first layer, shared by all components) or
                ``(Q, n, d)``.

        Returns:
            ``(Q, n, d)``: component ``q`` gets ``mean_q + sqrt(var_q) * xi_q``.
        """
        return mean + var.sqrt() * self.sigma_points.unsqueeze(-2)
