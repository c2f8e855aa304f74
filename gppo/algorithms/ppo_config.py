"""PPO's hyperparameters (:class:`PPOConfig`), importable without torch: a study file's
checks build it (``gppo.algorithms.catalogue``); ``gppo.algorithms.ppo`` trains with it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from gppo.algorithms import config_checks as checks
from gppo.choices import ActionHandling, Activation, KLStopRule


@dataclass(frozen=True)
class PPOConfig:
    """PPO's hyperparameters; every field can be overridden by name."""

    rollout_steps: int = 256
    """Steps per env in one rollout; the rollout holds ``rollout_steps * num_envs`` transitions."""
    epochs: int = 10
    """Passes over the rollout per update."""
    minibatch_size: int = 64
    gamma: float = 0.99
    gae_lambda: float = 0.97
    clip_eps: float = 0.2
    target_kl: float | None = 0.01
    """KL early stopping: the policy stops once the approximate KL exceeds 1.5x this (see
    ``kl_stop``); ``None`` disables early stopping."""
    kl_stop: KLStopRule = "rollout"
    """How ``target_kl`` is applied. ``"rollout"`` (Spinning Up's rule, the default): after each
    epoch the KL is measured over the whole rollout, and once it is above the limit the policy
    takes no more steps while the value function trains for all its epochs. ``"minibatch"``
    (SB3's rule): a minibatch whose KL is above the limit ends the whole update, value function
    included (``gppo.algorithms.early_stopping``)."""
    policy_lr: float = 3e-4
    value_lr: float = 1e-3
    vf_coef: float = 0.5
    """c1: weight of the value loss in the joint loss (matters through gradient clipping)."""
    ent_coef: float = 0.0
    """c2: weight of the entropy bonus."""
    max_grad_norm: float | None = 0.5
    hidden: tuple[int, ...] = (64, 64)
    activation: Activation = "tanh"
    log_std_init: float = 0.0
    normalize_advantages: bool = True
    """Standardise advantages (zero mean, unit std), over ``advantage_scope``."""
    normalize_obs: bool = True
    normalize_values: bool = True
    """Learn values of standardised returns (running mean/std, de-normalised for GAE); tasks with
    large per-step rewards, such as Pendulum-v1, stay near random without it (docs/design.md)."""
    adam_eps: float = 1e-5
    #: Fields added after runs had been recorded, each with the value that computes as those
    #: runs did (``registry.hashed_config`` leaves them out of a run's hash at that value).
    ADDED_LATER: ClassVar[Mapping[str, Any]] = {
        "advantage_scope": "rollout",
        "action_handling": "scaled",
        "stop_failing_every": None,
        "stop_failing_window": 50,
        "stop_failing_below": 50.0,
    }

    advantage_scope: Literal["rollout", "minibatch"] = "rollout"
    """Where advantages are standardised: once over the whole rollout (Spinning Up, ours) or
    per minibatch (Stable-Baselines3)."""
    action_handling: ActionHandling = "scaled"
    """How actions reach the env (``gppo.agent.ActionHandling``): ``scaled`` (ours: the policy
    acts in ``[-1, 1]``, mapped onto the env's box), ``clipped`` (SB3: env units, clipped to the
    box) or ``raw`` (env units, unclipped)."""
    stop_failing_every: int | None = None
    """The GPPO authors' early stop (``gppo.algorithms.failing_stop``): at every this-many-th
    training episode, end the run if the mean return of the last ``stop_failing_window`` is
    below ``stop_failing_below``; ``None`` (default) never ends a run early."""
    stop_failing_window: int = 50
    stop_failing_below: float = 50.0

    def __post_init__(self) -> None:
        positive = ("rollout_steps", "epochs", "minibatch_size", "policy_lr", "value_lr")
        checks.required_positive("ppo", self, positive)
        checks.discounts("ppo", self)
        if self.clip_eps <= 0:
            raise ValueError(f"ppo: clip_eps must be positive, got {self.clip_eps}")
        checks.positive("ppo", self, ("max_grad_norm", "adam_eps"))
        checks.non_negative("ppo", self, ("vf_coef", "ent_coef"))
        checks.widths("ppo", self, ("hidden",))
        checks.target_kl("ppo", self)
        checks.positive("ppo", self, ("stop_failing_every", "stop_failing_window"))
