"""Which arithmetic the large matrix products use: float32, or bfloat16 on matrix units.

Two places can choose: GPPO's DSPP gradient products (``GPPOConfig.gradient_products``) and
DDPG's update (``DDPGConfig.update_matmuls``: its 256x256 MLPs at batch 256 are products
throughout). PPO's 64x64 networks at minibatch 64 are too small for the units to matter.

A DSPP layer's backward has two products of the size of its forward's largest one (``(M, Q n) x
(Q n, M + 1)`` and ``(Q n, M + 1) x (M + 1, M)``, see
:class:`gppo.models.kernel_marginals.KernelMarginals`). On a CPU with bfloat16 matrix units
(Intel AMX, or AVX-512 BF16), oneDNN computes float32 products from bfloat16-rounded inputs
with float32 accumulation when PyTorch's float32 matmul precision is
``"medium"``: about 3.5x faster for those products here (docs/design.md). Rounding the inputs
costs accuracy, so it is used only where measured harmless:

- never in a forward pass: means and variances stay float32 throughout (near the inducing
  points a layer's variance is a difference of nearly equal terms, and bfloat16 inputs there
  gave relative errors of order one);
- in the two backward products only, where it moves every parameter's gradient by at most
  ``1e-2`` of its norm, typically ``1e-3`` (float64 reference,
  ``tests/engine/test_matmul_precision.py``): far below the minibatch noise that Adam already
  averages.

DDPG's MLPs have no such cancellation; there the whole update (forward and backward, not the
acting) may use bfloat16 inputs. Its weight gradients move by up to ~8% of their norm (the test
holds them against float64), so DDPG's default stays float32 until a learning check says more.

``"auto"`` takes bfloat16 where the CPU has those units and float32 elsewhere (a CPU without them
gains nothing and, emulating bfloat16, could lose), so a run's numerics depend on its machine:
the resolved choice is recorded with every run. Both GPPO and DDPG default to float32: the
measured gain was small (GPPO) or the gradients too coarse (DDPG) to change a default whose
results are the same on every machine.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

import torch

from gppo.choices import MatmulArithmetic

ResolvedArithmetic = Literal["float32", "bfloat16"]


def has_bf16_matrix_units() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AMX tiles or AVX-512 BF16)."""
    if not torch.backends.mkldnn.is_available():  # type: ignore[no-untyped-call]  # torch stubs
        return False
    cpu = torch.cpu
    amx = getattr(cpu, "_is_amx_tile_supported", lambda: False)
    avx512_bf16 = getattr(cpu, "_is_avx512_bf16_supported", lambda: False)
    return bool(amx() or avx512_bf16())


def resolve(choice: MatmulArithmetic, bf16_units: bool | None = None) -> ResolvedArithmetic:
    """The arithmetic ``choice`` means on this machine (``bf16_units`` overrides detection)."""
    if choice != "auto":
        return choice
    units = has_bf16_matrix_units() if bf16_units is None else bf16_units
    return "bfloat16" if units else "float32"


@contextmanager
def products_in(arithmetic: ResolvedArithmetic) -> Iterator[None]:
    """Float32 products inside the block computed in ``arithmetic``: ``"bfloat16"`` sets
    PyTorch's float32 matmul precision to ``"medium"`` (bfloat16 inputs, float32 accumulation),
    ``"float32"`` to ``"highest"``; the previous setting is restored after."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("medium" if arithmetic == "bfloat16" else "highest")
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(previous)
