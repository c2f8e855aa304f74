"""DDPG's Polyak averaging of target networks, against a hand computation."""

from __future__ import annotations

import pytest
import torch

from gppo.algorithms.ddpg import polyak_update


def _pair() -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    f64 = torch.float64
    target = [torch.tensor([1.0, 2.0], dtype=f64), torch.tensor([[0.0]], dtype=f64)]
    source = [torch.tensor([3.0, -2.0], dtype=f64), torch.tensor([[10.0]], dtype=f64)]
    return target, source


def test_polyak_rho_0995_by_hand() -> None:
    """target <- 0.995 * target + 0.005 * source, in place; the source is untouched."""
    target, source = _pair()
    before = list(target)
    polyak_update(target, source, 0.995)
    # 0.995*1 + 0.005*3 = 1.01; 0.995*2 + 0.005*-2 = 1.98; 0.995*0 + 0.005*10 = 0.05
    torch.testing.assert_close(target[0], torch.tensor([1.01, 1.98], dtype=torch.float64))
    torch.testing.assert_close(target[1], torch.tensor([[0.05]], dtype=torch.float64))
    assert all(a is b for a, b in zip(before, target, strict=True))  # same tensors: in place
    torch.testing.assert_close(source[0], torch.tensor([3.0, -2.0], dtype=torch.float64))


def test_polyak_rho_zero_copies_source() -> None:
    """rho = 0 makes the target an exact copy of the source."""
    target, source = _pair()
    polyak_update(target, source, 0.0)
    for t, s in zip(target, source, strict=True):
        assert torch.equal(t, s)


def test_polyak_on_parameters_needing_grad() -> None:
    """Works on live parameters (no autograd error) and leaves them leaves without history."""
    target = [torch.nn.Parameter(torch.zeros(3), requires_grad=False)]
    source = [torch.nn.Parameter(torch.ones(3))]
    polyak_update(target, source, 0.5)
    assert target[0].tolist() == pytest.approx([0.5, 0.5, 0.5])
    assert target[0].grad_fn is None
