"""Deep Sigma-Point Processes (Jankowiak et al. 2020) with a marginal-only forward pass.

A DSPP layer holds ``D`` independent sparse variational GPs on ``d``-dimensional inputs, each
with ``M`` learned inducing inputs, an RBF-ARD kernel with an output scale, a linear (hidden
layers) or constant (output layers) mean, and a whitened variational distribution
``q(u) = N(m, S)`` (mean-field ``S = diag(s^2)`` or full ``S = C C^T``). The parameters are the
ones GPyTorch's ``DSPPLayer`` with ``VariationalStrategy`` holds, with the same constraints
(softplus), so that ``tests/test_dspp.py`` can copy them into GPyTorch and compare.

Why not GPyTorch's own forward: it builds the joint ``(M + n) x (M + n)`` kernel for every
sigma point and output, factorises ``K_zz`` per sigma point and evaluates the first layer ``Q``
times; a Walker2d-sized minibatch costs about 3x ours on a CPU (docs/design.md). Only marginals
are ever needed, so here each layer

- factorises its ``K_zz + jitter I`` once per forward (:meth:`SigmaPointLayer.factorise`) and
  shares that across sigma points and inputs,
- computes, for inputs ``X``, only ``mean = mu(X) + K_xz L^-T m`` and
  ``var = k(x, x) + jitter + sum_m A_m^2 (S_mm - 1)`` with ``A = L^-1 K_zx`` (mean-field; the
  full case uses ``||C^T A||^2 - ||A||^2``), never an ``n x n`` matrix,
- and the network evaluates the first layer once, not ``Q`` times.

Sigma points (GPyTorch's "quadrature sites"): layer ``l > 1`` feeds its GPs, for component
``q``, with ``mu_{l-1,q} + sigma_{l-1,q} * xi_{l,q}``; the output is the ``Q``-component mixture
``sum_q w_q N(y | mu_q, sigma_q^2)`` with learned ``log w = raw - logsumexp(raw)``.

When parameters are frozen (rollouts), :meth:`SigmaPointLayer.factorise` under ``no_grad`` gives
a cache of everything that depends only on parameters, so a step costs a kernel row and two
small matrix products per layer.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gppo.choices import CovarianceKind, LinearMeanInit
from gppo.errors import NumericalError
from gppo.models.matmul_precision import ResolvedArithmetic, products_in

log = logging.getLogger(__name__)

MeanKind = Literal["linear", "constant"]


def log_floor(dtype: torch.dtype) -> float:
    """The log-kernel's floor: just above the log of ``dtype``'s smallest normal number.

    On x86 CPUs PyTorch's vectorised ``exp`` leaves its fast path for arguments whose result
    is below the smallest normal number (about -87.3 in float32) and runs 10-25x slower there
    (``benchmarks/gppo_speed.py``); in 348 dimensions (Humanoid-v5) most of a layer's kernel
    lies there. Flooring the argument first changes no kernel value by more than ~1e-38
    (float32) or ~1e-307 (float64): the kernel is that small or smaller either way.
    """
    return math.log(torch.finfo(dtype).tiny) + 0.5


def _inv_softplus(x: float) -> float:
    return float(torch.log(torch.expm1(torch.tensor(x, dtype=torch.float64))))


@dataclass
class LayerFactors:
    """What one forward needs of a layer's parameters, computed once and shared.

    Shapes: ``D`` GPs, ``M`` inducing points, ``d`` input dims.

    Attributes:
        z_aug: ``(D, d + 2, M)`` the columns ``[z / l, 1, log s - |z / l|^2 / 2]`` per inducing
            point: ``log k(x, z) = [x / l, -|x / l|^2 / 2, 1] . z_aug`` (see :meth:`marginals`).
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
    """``K_xz = exp(x_aug @ z_aug)``, ``(D, B, M)``, its argument floored at :func:`log_floor`."""
    return torch.bmm(x_aug, z_aug).clamp_min_(log_floor(x_aug.dtype)).exp_()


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
    with long lengthscales and the default jitter its float32 variance was off by 1e-2,
    against 1e-5 here. ``tests/test_matmul_precision.py`` holds the float32 path to float64
    there.) ``tests/test_dspp.py`` checks the result against GPyTorch,
    ``tests/test_gppo_model.py`` against autograd.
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


ROW_BLOCK = 512


def _weighted_square_sums(a: Tensor, c: Tensor) -> Tensor:
    """``sum_m a_nm^2 c_m``: ``a (D, N, M)``, ``c (D, 1, M)`` -> ``(D, N)``, in blocks of rows:
    a whole ``(D, N, M)`` temporary would be written to fresh memory and read back."""
    out = torch.empty(a.shape[:-1], dtype=a.dtype, device=a.device)
    for start in range(0, a.shape[1], ROW_BLOCK):
        rows = a[:, start : start + ROW_BLOCK]
        torch.linalg.vecdot(rows * c, rows, out=out[:, start : start + ROW_BLOCK])
    return out


class WhitenedFactor(torch.autograd.Function):
    """``K -> [L^-T | L^-T m]`` for ``L L^T = K`` (batched ``(D, M, M)``; ``m: (D, M)``),
    differentiated in closed form.

    ``chol`` is ``L``, found beforehand without autograd (the jitter retries of
    :meth:`SigmaPointLayer.factorise`); the forward only inverts it. With ``X = L^-1``,
    ``dL = L Phi(X dK X^T)`` (``Phi``: the lower triangle with the diagonal halved) gives
    ``dX = -Phi(X dK X^T) X``, so for the gradient ``[G | g]`` of the output::

        d_m = X g,   A = G^T X^T + m d_m^T,   dK = -1/2 X^T (Phi(A) + Phi(A)^T) X

    (symmetrised, as ``K`` is): three ``M x M`` products, where autograd through ``cholesky``
    and ``solve_triangular`` makes several triangular solves and masks, and one node for the
    factor and the whitened mean together. ``tests/test_gppo_model.py`` checks it against that
    autograd path in float64 and by central differences.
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
        layer = self.layers[i]
        assert isinstance(layer, SigmaPointLayer)
        return layer

    def factorise(self) -> list[LayerFactors]:
        return [self.layer(i).factorise() for i in range(len(self.layers))]

    def kl_divergence(self) -> Tensor:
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
