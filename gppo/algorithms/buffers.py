"""Storage for on-policy rollouts and off-policy replay."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from gppo.algorithms.returns import gae


class Rollout:
    """One on-policy rollout of ``T`` steps from ``N`` envs, preallocated ``(T, N, ...)`` arrays.

    ``obs`` holds *normalised* observations, exactly what the policy saw when it acted, so that
    stored log-probabilities match a re-evaluation under the same parameters.
    """

    def __init__(self, steps: int, num_envs: int, obs_dim: int, act_dim: int) -> None:
        shape = (steps, num_envs)
        self.obs = np.zeros((*shape, obs_dim), dtype=np.float32)
        self.actions = np.zeros((*shape, act_dim), dtype=np.float32)
        self.log_probs = np.zeros(shape, dtype=np.float32)
        self.values = np.zeros(shape, dtype=np.float32)
        self.next_values = np.zeros(shape, dtype=np.float32)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.terminated = np.zeros(shape, dtype=bool)
        self.done = np.zeros(shape, dtype=bool)
        self.steps = steps


class Minibatch(NamedTuple):
    """A training minibatch, flattened over time and envs: ``(B, ...)`` tensors."""

    obs: Tensor
    actions: Tensor
    log_probs: Tensor
    advantages: Tensor
    returns: Tensor


class ReplayTransitions(NamedTuple):
    """A batch sampled from the replay buffer: ``(B, ...)`` tensors."""

    obs: Tensor
    actions: Tensor
    rewards: Tensor
    next_obs: Tensor
    terminated: Tensor


class ReplayBuffer:
    """A ring buffer of transitions ``(s, a, r, s', terminated)`` with uniform sampling.

    Observations are stored raw (unnormalised) so that, if a normaliser is used, sampled batches
    are normalised with its current statistics. ``terminated`` excludes time-limit truncation:
    a truncated transition is bootstrapped like any other.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self._next = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Store a batch of ``B`` transitions (one per sub-env): ``(B, ...)`` arrays."""
        for j in range(obs.shape[0]):
            i = self._next
            self.obs[i] = obs[j]
            self.actions[i] = actions[j]
            self.rewards[i] = rewards[j]
            self.next_obs[i] = next_obs[j]
            self.terminated[i] = terminated[j]
            self._next = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def state_dict(self) -> dict[str, object]:
        """The stored transitions (only the filled rows) and the ring position."""
        n = self.size
        return {
            "capacity": self.capacity,
            "size": n,
            "next": self._next,
            "obs": self.obs[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "actions": self.actions[:n].copy(),
            "rewards": self.rewards[:n].copy(),
            "terminated": self.terminated[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        if int(state["capacity"]) != self.capacity:  # type: ignore[call-overload]
            raise ValueError(
                f"replay buffer state has capacity {state['capacity']}, this one {self.capacity}"
            )
        n = self.size = int(state["size"])  # type: ignore[call-overload]
        self._next = int(state["next"])  # type: ignore[call-overload]
        for name in ("obs", "next_obs", "actions", "rewards", "terminated"):
            getattr(self, name)[:n] = state[name]

    def sample_indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        return rng.integers(0, self.size, size=batch_size)

    def gather(self, idx: np.ndarray, device: torch.device) -> ReplayTransitions:
        """The transitions at ``idx`` as float32 tensors (observations still raw)."""
        return ReplayTransitions(
            obs=torch.from_numpy(self.obs[idx]).to(device),
            actions=torch.from_numpy(self.actions[idx]).to(device),
            rewards=torch.from_numpy(self.rewards[idx]).to(device),
            next_obs=torch.from_numpy(self.next_obs[idx]).to(device),
            terminated=torch.from_numpy(self.terminated[idx]).to(device),
        )


def epoch_minibatches(n: int, batch_size: int, rng: np.random.Generator) -> list[Tensor]:
    """One shuffled pass over ``n`` samples: index tensors of ``batch_size`` (the last smaller
    when ``batch_size`` does not divide ``n``). Draws one permutation from ``rng``."""
    perm = torch.from_numpy(rng.permutation(n))
    return [perm[start : start + batch_size] for start in range(0, n, batch_size)]


def flatten_rollout(
    rollout: Rollout, steps: int, gamma: float, lam: float, device: torch.device
) -> dict[str, Tensor]:
    """GAE over the first ``steps`` rows, then every array flattened to ``(steps * N, ...)``."""
    sl = slice(0, steps)
    advantages, returns = gae(
        rollout.rewards[sl],
        rollout.values[sl],
        rollout.next_values[sl],
        rollout.terminated[sl],
        rollout.done[sl],
        gamma,
        lam,
    )

    def flat(a: np.ndarray) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(a.reshape(-1, *a.shape[2:]))).to(device)

    return {
        "obs": flat(rollout.obs[sl]),
        "actions": flat(rollout.actions[sl]),
        "log_probs": flat(rollout.log_probs[sl]),
        "values": flat(rollout.values[sl]),
        "advantages": flat(advantages),
        "returns": flat(returns),
    }
