"""Contiguous parameter storage: one flat tensor per network for its values and gradients.

PyTorch on a CPU spends most of a small network's update in per-tensor overhead: Adam, gradient
clipping and zeroing each touch every weight and bias separately. Rebinding a module's
parameters as views into one flat tensor (and their ``.grad`` as views into one flat gradient)
lets those steps run once per network. Autograd accumulates into an existing ``.grad`` in place,
so backward writes straight into the flat gradient; ``zero_grad`` must therefore zero in place
(``set_to_none=False``), never drop the views.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def flatten_parameters(module: nn.Module) -> nn.Parameter:
    """Make ``module``'s parameters views of one flat parameter and return it.

    The returned parameter's ``.grad`` is the flat gradient; give *it* to the optimiser instead
    of ``module.parameters()``. Move the module to its device before calling this: ``.to()``
    afterwards would break the views. ``load_state_dict`` copies in place and keeps them.
    """
    return flatten_tensors([p for p in module.parameters() if p.requires_grad])


def flatten_tensors(params: Sequence[nn.Parameter]) -> nn.Parameter:
    """Make ``params`` views of one flat parameter and return it (as :func:`flatten_parameters`
    does for a whole module); used where a model's parameters split into groups that step
    separately."""
    if not params:
        raise ValueError("flatten_parameters: the module has no trainable parameters")
    device, dtype = params[0].device, params[0].dtype
    total = sum(p.numel() for p in params)
    flat = nn.Parameter(torch.empty(total, device=device, dtype=dtype))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            flat[offset : offset + n].copy_(p.reshape(-1))
            p.data = flat.data[offset : offset + n].view_as(p)
            p.grad = flat.grad[offset : offset + n].view_as(p)
            offset += n
    return flat


def clip_grad_norm(flat_params: list[nn.Parameter], max_norm: float) -> torch.Tensor:
    """Scale the gradients of flat parameters so that their joint L2 norm is <= ``max_norm``.

    Same rule as ``torch.nn.utils.clip_grad_norm_``: multiply by ``min(1, max_norm / (norm +
    1e-6))``. Returns the norm before clipping (a scalar tensor).
    """
    grads = [p.grad for p in flat_params if p.grad is not None]
    norm: torch.Tensor = torch.linalg.vector_norm(
        torch.stack([torch.linalg.vector_norm(g) for g in grads])
    )
    coef = (max_norm / (norm + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef)
    return norm
