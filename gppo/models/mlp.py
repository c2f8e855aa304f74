"""MLP networks for PPO and DDPG.

Actions live in a *canonical* space where ``[-1, 1]`` maps to the env's ``[low, high]`` (the
:class:`~gppo.agent.Agent` does the affine map and clips), so the networks never see env units.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from gppo.choices import ActionMode, Activation

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
_LOG_2PI = math.log(2.0 * math.pi)


def mlp(
    sizes: Sequence[int],
    activation: Activation,
    output_gain: float = 1.0,
    orthogonal: bool = True,
) -> nn.Sequential:
    """A plain MLP ``sizes[0] -> ... -> sizes[-1]`` with the activation between layers.

    With ``orthogonal=True``, weights get orthogonal init (gain sqrt(2) in hidden layers,
    ``output_gain`` on the last) and zero biases, as in PPO's reference implementations.
    """
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        if orthogonal:
            last = i == len(sizes) - 2
            nn.init.orthogonal_(linear.weight, gain=output_gain if last else math.sqrt(2.0))
            nn.init.zeros_(linear.bias)
        layers.append(linear)
        if i < len(sizes) - 2:
            layers.append(_ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


def gaussian_log_prob(actions: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Log-density of a diagonal Gaussian, summed over the action dimension.

    Args:
        actions, mean: ``(B, act_dim)``; log_std: ``(act_dim,)`` or ``(B, act_dim)``.

    Returns:
        ``(B,)``. Written out rather than through ``torch.distributions``, which costs more
        than the arithmetic at these sizes.
    """
    z = (actions - mean) * torch.exp(-log_std)
    return -(0.5 * z.pow(2) + log_std).sum(-1) - 0.5 * _LOG_2PI * actions.shape[-1]


def gaussian_entropy(log_std: Tensor) -> Tensor:
    """Entropy of a diagonal Gaussian with ``log_std: (act_dim,)``, summed: a scalar."""
    return (log_std + 0.5 * (1.0 + _LOG_2PI)).sum()


class GaussianPolicy(nn.Module):
    """PPO's policy: an MLP mean and a state-independent, learned log standard deviation."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        activation: Activation,
        log_std_init: float,
    ) -> None:
        super().__init__()
        # Small output gain: the initial policy is close to zero-mean, so exploration is set by
        # log_std rather than by random weights.
        self.mean_net = mlp([obs_dim, *hidden, act_dim], activation, output_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: Tensor) -> Tensor:
        """Action means ``(B, act_dim)`` for normalised observations ``(B, obs_dim)``."""
        return self.mean_net(obs)  # type: ignore[no-any-return]  # nn.Sequential is untyped

    def act(self, obs: Tensor, mode: ActionMode, generator: torch.Generator | None) -> Tensor:
        """Canonical actions ``(B, act_dim)``: the mean, or (``sampled``, ``authors``) a
        sample from the Gaussian."""
        mean = self.forward(obs)
        if mode == "mean":
            return mean
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        return mean + noise * self.log_std.exp()


class ValueNet(nn.Module):
    """State-value critic ``V(s)``: ``(B, obs_dim) -> (B,)``."""

    def __init__(self, obs_dim: int, hidden: Sequence[int], activation: Activation) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 1], activation, output_gain=1.0)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs).squeeze(-1)  # type: ignore[no-any-return]  # untyped Sequential


class DeterministicActor(nn.Module):
    """DDPG's actor ``mu(s)``: an MLP squashed by tanh into the canonical ``[-1, 1]`` box."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], activation: Activation
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim], activation, orthogonal=False)

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.net(obs))

    def act(self, obs: Tensor, mode: ActionMode, generator: torch.Generator | None) -> Tensor:
        """``mu(s)`` in every mode; DDPG's exploration noise is added by the training loop."""
        del mode, generator  # a deterministic policy acts the same either way
        return self.forward(obs)


class QNet(nn.Module):
    """Action-value critic ``Q(s, a)``: ``(B, obs_dim), (B, act_dim) -> (B,)``."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], activation: Activation
    ) -> None:
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1], activation, orthogonal=False)

    def forward(self, obs: Tensor, actions: Tensor) -> Tensor:
        return self.net(torch.cat([obs, actions], dim=-1)).squeeze(-1)  # type: ignore[no-any-return]
