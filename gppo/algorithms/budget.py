"""How long a run trains: a number of env steps or of completed training episodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from gppo.errors import UsageError


@dataclass(frozen=True)
class Budget:
    """A training budget: ``amount`` env steps (summed over parallel envs) or episodes.

    The GPPO paper counts episodes (10k on Walker2d); most baselines count steps. A vector env
    steps all its copies at once, so a step budget is met to within ``num_envs - 1`` steps (it
    is exact when ``num_envs`` divides it); an episode budget is checked after each update
    (PPO, GPPO) or each step (DDPG), so a run stops at the first check where it is met.
    """

    amount: int
    unit: Literal["steps", "episodes"] = "steps"

    def __post_init__(self) -> None:
        if isinstance(self.amount, bool) or not isinstance(self.amount, int) or self.amount <= 0:
            raise UsageError(
                f"the budget must be a positive number of {self.unit}, got {self.amount}"
            )
        if self.unit not in ("steps", "episodes"):
            raise UsageError(f"a budget counts steps or episodes, not {self.unit!r}")

    def done(self, env_steps: int, episodes: int) -> bool:
        """Whether a run that has taken ``env_steps`` and finished ``episodes`` is complete."""
        return (env_steps if self.unit == "steps" else episodes) >= self.amount

    def steps_left(self, env_steps: int) -> int | None:
        """Env steps still allowed, or ``None`` when the budget counts episodes."""
        return self.amount - env_steps if self.unit == "steps" else None

    def __str__(self) -> str:
        return f"{self.amount} {self.unit}"
