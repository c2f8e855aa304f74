"""DDPG's hyperparameters (:class:`DDPGConfig`), importable without torch: a study file's
checks build it (``gppo.algorithms.catalogue``); ``gppo.algorithms.ddpg`` trains with it."""

from __future__ import annotations

from dataclasses import dataclass

from gppo.algorithms import config_checks as checks
from gppo.choices import Activation, MatmulArithmetic


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG's hyperparameters; every field can be overridden by name."""

    buffer_size: int = 1_000_000
    batch_size: int = 100
    gamma: float = 0.99
    polyak: float = 0.995
    """rho in ``theta_targ <- rho * theta_targ + (1 - rho) * theta``."""
    policy_lr: float = 1e-3
    q_lr: float = 1e-3
    exploration_noise: float = 0.1
    start_steps: int = 10_000
    """Env steps of uniform-random actions before the actor takes over."""
    update_after: int = 1_000
    """Env steps collected before the first update."""
    update_every: int = 50
    """Env steps between update phases; each phase takes ``update_every`` gradient steps."""
    hidden: tuple[int, ...] = (256, 256)
    activation: Activation = "relu"
    normalize_obs: bool = False
    report_every: int = 1_000
    """Env steps between progress reports."""
    update_matmuls: MatmulArithmetic = "float32"
    """Arithmetic of the update's matrix products (``gppo.models.matmul_precision``):
    ``"bfloat16"`` rounds their inputs to bfloat16 for the CPU's matrix units (float32
    accumulation; ~1.25x end to end on Walker2d-v5 here), ``"float32"`` never does, ``"auto"``
    takes bfloat16 where the CPU has those units. Acting is float32 either way. The default is
    float32: bfloat16 moves the weight gradients by up to ~8% of their norm, and its effect on
    learning has not been measured yet. Recorded with the run (``TrainResult.numerics``)."""

    def __post_init__(self) -> None:
        sizes = ("buffer_size", "batch_size", "update_every", "report_every")
        checks.required_positive("ddpg", self, sizes)
        if not 0 <= self.polyak < 1:
            raise ValueError(f"ddpg: polyak must be in [0, 1), got {self.polyak}")
        checks.non_negative("ddpg", self, ("start_steps", "update_after", "exploration_noise"))
        checks.positive("ddpg", self, ("policy_lr", "q_lr"))
        checks.widths("ddpg", self, ("hidden",))
        if not 0 < self.gamma <= 1:
            raise ValueError(f"ddpg: gamma must be in (0, 1], got {self.gamma}")
