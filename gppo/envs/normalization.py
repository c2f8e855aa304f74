"""Running statistics for observation (and value-target) normalisation.

The statistics are part of the trained agent: they are saved in its checkpoint and frozen at
evaluation, so an evaluated policy sees inputs scaled exactly as they were at the end of training.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class RunningMeanStd:
    """Mean and variance of a stream of ``(B, *shape)`` batches (Chan et al. parallel update).

    Float64 accumulators: float32 loses precision after millions of samples.
    """

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 0.0

    def update(self, batch: np.ndarray) -> None:
        """Fold in a batch ``(B, *shape)``."""
        batch = np.asarray(batch, dtype=np.float64)
        n = batch.shape[0]
        if n == 0:
            return
        b_mean = batch.mean(axis=0)
        b_var = batch.var(axis=0)
        if self.count == 0:
            self.mean, self.var, self.count = b_mean, b_var, float(n)
            return
        total = self.count + n
        delta = b_mean - self.mean
        self.mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + b_var * n + delta**2 * (self.count * n / total)
        self.var = m2 / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + 1e-8)

    def state_dict(self) -> dict[str, object]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.var = np.array(state["var"], dtype=np.float64)
        self.count = float(state["count"])  # type: ignore[arg-type]  # saved as a float


@dataclass
class ObservationNormalizer:
    """Standardise observations with running statistics, clipped to ``[-clip, clip]``.

    ``enabled=False`` makes it the identity (DDPG's default), so every agent carries one and the
    checkpoint format is the same for all algorithms.
    """

    obs_dim: int
    enabled: bool = True
    clip: float = 10.0

    def __post_init__(self) -> None:
        self.stats = RunningMeanStd((self.obs_dim,))
        self._refresh()

    def _refresh(self) -> None:
        # Cached float32 scale and shift: normalising is on the per-step hot path.
        self._mean32 = self.stats.mean.astype(np.float32)
        self._inv_std32 = (1.0 / self.stats.std).astype(np.float32)

    def update(self, obs: np.ndarray) -> None:
        """Fold a batch ``(B, obs_dim)`` into the statistics (training only)."""
        if self.enabled:
            self.stats.update(obs)
            self._refresh()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Normalise ``(B, obs_dim)`` observations to float32 with the current statistics."""
        obs = np.asarray(obs, dtype=np.float32)
        if not self.enabled:
            return obs
        out = (obs - self._mean32) * self._inv_std32
        np.clip(out, -self.clip, self.clip, out=out)
        return out

    def state_dict(self) -> dict[str, object]:
        return {"enabled": self.enabled, "clip": self.clip, **self.stats.state_dict()}

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.enabled = bool(state["enabled"])
        self.clip = float(state["clip"])  # type: ignore[arg-type]  # saved as a float
        self.stats.load_state_dict(state)
        self._refresh()
