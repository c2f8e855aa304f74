"""A trained agent: a policy network plus what it needs to act in an env.

The agent owns the observation normaliser (frozen: acting never updates it) and the map from
a policy's actions to the env's (:class:`ActionScaler`). Actions outside the box (a Gaussian
sample can be) are clipped, never squashed, so PPO's log-probabilities stay those of the
unclipped sample it stored; or, by option, passed on as they are.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch
from torch import Tensor, nn

from gppo.choices import ActionHandling, ActionMode
from gppo.envs.normalization import ObservationNormalizer


class Policy(Protocol):
    """What an agent needs of a policy network."""

    def act(self, obs: Tensor, mode: ActionMode, generator: torch.Generator | None) -> Tensor:
        """Canonical actions ``(B, act_dim)`` for normalised observations ``(B, obs_dim)``,
        acting in ``mode`` (:data:`gppo.choices.ActionMode`)."""
        ...

    def eval(self) -> nn.Module: ...


class ActionScaler:
    """A policy's actions ``(B, d)`` -> the env's, by ``handling`` (:data:`ActionHandling`)."""

    def __init__(
        self, low: np.ndarray, high: np.ndarray, handling: ActionHandling = "scaled"
    ) -> None:
        self.handling = handling
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError("action bounds must be finite to map canonical actions onto them")
        self.low = low.astype(np.float32)
        self.high = high.astype(np.float32)
        self._centre = ((high + low) / 2.0).astype(np.float32)
        self._half = ((high - low) / 2.0).astype(np.float32)

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """``(B, act_dim)`` policy actions -> env actions."""
        if self.handling == "raw":
            return actions
        if self.handling == "clipped":
            clipped: np.ndarray = np.clip(actions, self.low, self.high)
            return clipped
        out: np.ndarray = np.clip(actions * self._half + self._centre, self.low, self.high)
        return out


class Agent:
    """Acts in an env from raw observations; used by evaluation and by checkpoints."""

    def __init__(
        self,
        policy: Policy,
        normalizer: ObservationNormalizer,
        scaler: ActionScaler,
        device: torch.device,
    ) -> None:
        self.policy = policy
        self.normalizer = normalizer
        self.scaler = scaler
        self.device = device

    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        mode: ActionMode = "mean",
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Env actions ``(B, act_dim)`` for raw observations ``(B, obs_dim)``, acting in
        ``mode`` (:data:`gppo.choices.ActionMode`)."""
        obs_t = torch.from_numpy(self.normalizer(obs)).to(self.device)
        canonical = self.policy.act(obs_t, mode, generator)
        return self.scaler.to_env(canonical.cpu().numpy())
