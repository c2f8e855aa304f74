"""Forward and backward passes of a plain MLP written out by hand.

Why: on a CPU, a 64x64 network's minibatch update is dominated by per-operation overhead, and
autograd adds a graph node, a saved tensor and an engine dispatch for every op (measured here:
~0.9 ms of a ~1.3 ms PPO minibatch step went to forward+backward). The gradient of an MLP is
short to write down: for layer ``l`` with input ``h`` and output gradient ``d``,
``dW = d^T h``, ``db = sum(d)``, and the gradient passed down is ``(d W) * act'(h)``.
``tests/engine/test_backprop.py`` checks these against autograd.

The functions work on the ``nn.Sequential`` built by :func:`gppo.models.mlp.mlp` (alternating
``Linear`` and activation modules, no activation after the last ``Linear``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _layers(net: nn.Sequential) -> tuple[list[nn.Linear], str]:
    linears = [m for m in net if isinstance(m, nn.Linear)]
    acts = {type(m) for m in net if not isinstance(m, nn.Linear)}
    if acts - {nn.Tanh, nn.ReLU} or len(acts) > 1:
        raise TypeError("backprop: only Linear layers with one of Tanh or ReLU are supported")
    return linears, "relu" if nn.ReLU in acts else "tanh"


@torch.no_grad()
def mlp_forward(net: nn.Sequential, x: Tensor) -> tuple[Tensor, list[Tensor]]:
    """Output ``(B, out)`` for input ``(B, in)``, and the activations the backward pass needs.

    Runs without autograd: nothing is recorded, so call :func:`mlp_backward` for gradients.
    """
    linears, act = _layers(net)
    saved = [x]
    h = x
    for i, lin in enumerate(linears):
        h = torch.addmm(lin.bias, h, lin.weight.t())
        if i < len(linears) - 1:
            h = h.tanh_() if act == "tanh" else h.relu_()  # in place: h is a fresh addmm output
        saved.append(h)
    return h, saved


@torch.no_grad()
def mlp_backward(
    net: nn.Sequential,
    saved: list[Tensor],
    grad_out: Tensor,
    param_grads: bool = True,
    input_grad: bool = False,
) -> Tensor | None:
    """Backpropagate ``dL/d out`` through the network :func:`mlp_forward` ran.

    Args:
        net: the network.
        saved: the activations :func:`mlp_forward` returned.
        grad_out: ``(B, out)``, the loss's gradient with respect to the network's output.
        param_grads: write the parameters' gradients into their ``.grad``. They are
            *overwritten* (``out=``), not accumulated; each parameter must already have a
            ``.grad`` of its shape (see :func:`gppo.models.flat.flatten_parameters`).
        input_grad: also return ``dL/d input``, ``(B, in)`` (DDPG's actor loss needs the
            critic's gradient with respect to its action input, not its weight gradients).

    Returns:
        The input gradient when ``input_grad`` is set, else ``None``.
    """
    linears, act = _layers(net)
    d = grad_out
    for i in range(len(linears) - 1, -1, -1):
        lin = linears[i]
        if param_grads:
            assert lin.weight.grad is not None and lin.bias.grad is not None
            torch.mm(d.t(), saved[i], out=lin.weight.grad)
            torch.sum(d, dim=0, out=lin.bias.grad)
        if i > 0 or input_grad:
            d = torch.mm(d, lin.weight)
        if i > 0:
            h = saved[i]  # the activation's output: both derivatives are functions of it
            if act == "tanh":
                d = torch.ops.aten.tanh_backward(d, h)
            else:
                d = torch.ops.aten.threshold_backward(d, h, 0.0)
    return d if input_grad else None
