"""Bookkeeping of episode returns and lengths across the sub-envs of a vector env."""

from __future__ import annotations

import numpy as np


class EpisodeTracker:
    """Accumulates per-sub-env returns; hands out finished episodes.

    ``step`` takes the rewards ``(N,)`` and done flags ``(N,)`` of one vector step.
    """

    def __init__(self, num_envs: int) -> None:
        self._returns = np.zeros(num_envs, dtype=np.float64)
        self._lengths = np.zeros(num_envs, dtype=np.int64)
        self.finished_returns: list[float] = []
        self.finished_lengths: list[int] = []
        self.finished_steps: list[int] = []
        self.count = 0

    def step(self, rewards: np.ndarray, done: np.ndarray, env_steps: int) -> None:
        self._returns += rewards
        self._lengths += 1
        if done.any():
            for i in np.flatnonzero(done):
                self.finished_returns.append(float(self._returns[i]))
                self.finished_lengths.append(int(self._lengths[i]))
                self.finished_steps.append(env_steps)
                self._returns[i] = 0.0
                self._lengths[i] = 0
                self.count += 1

    def drain(self) -> tuple[tuple[float, ...], tuple[int, ...], tuple[int, ...]]:
        """The episodes finished since the last drain: returns, lengths, env step at the end."""
        out = (
            tuple(self.finished_returns),
            tuple(self.finished_lengths),
            tuple(self.finished_steps),
        )
        self.finished_returns, self.finished_lengths, self.finished_steps = [], [], []
        return out

    def state_dict(self) -> dict[str, object]:
        """Running returns and lengths per sub-env, the count, and undrained episodes."""
        return {
            "returns": self._returns.copy(),
            "lengths": self._lengths.copy(),
            "finished_returns": list(self.finished_returns),
            "finished_lengths": list(self.finished_lengths),
            "finished_steps": list(self.finished_steps),
            "count": self.count,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self._returns = np.array(state["returns"], dtype=np.float64)
        self._lengths = np.array(state["lengths"], dtype=np.int64)
        self.finished_returns = list(state["finished_returns"])  # type: ignore[call-overload]
        self.finished_lengths = list(state["finished_lengths"])  # type: ignore[call-overload]
        self.finished_steps = list(state["finished_steps"])  # type: ignore[call-overload]
        self.count = int(state["count"])  # type: ignore[call-overload]
