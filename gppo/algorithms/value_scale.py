"""The value scale: critics learn standardised returns, GAE works in return units.

Learning values of returns standardised by their running mean and std (and mapping the critic's
outputs back for GAE) is what let PPO learn Pendulum-v1 and GPPO's GP critic keep up with the
returns (docs/design.md).
"""

from __future__ import annotations

import numpy as np
from torch import Tensor

from gppo.envs.normalization import RunningMeanStd


class ValueScale:
    """Maps between return units and the standardised units a critic learns in.

    With ``enabled=False`` it is the identity.
    """

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.stats = RunningMeanStd(())
        self._mean, self._std = 0.0, 1.0

    @property
    def std(self) -> float:
        """The scale of returns (1 when disabled)."""
        return self._std

    def to_returns(self, v: Tensor) -> Tensor:
        if not self.enabled:
            return v
        return v * self._std + self._mean

    def to_normalised(self, returns: Tensor) -> Tensor:
        if not self.enabled:
            return returns
        return (returns - self._mean) / self._std

    def update(self, returns: np.ndarray) -> None:
        if self.enabled:
            self.stats.update(returns.reshape(-1))
            self._mean, self._std = float(self.stats.mean), float(self.stats.std)

    def state_dict(self) -> dict[str, object]:
        return self.stats.state_dict()

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.stats.load_state_dict(state)
        self._mean, self._std = float(self.stats.mean), float(self.stats.std)
