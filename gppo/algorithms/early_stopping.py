"""KL early stopping for PPO-style updates: when an update stops moving the policy.

Two rules, both with the usual threshold of ``1.5 * target_kl`` on the approximate KL
``E[(r - 1) - log r]`` between the policy that collected the rollout and the current one:

- ``"rollout"`` (Spinning Up's PPO): after each epoch the
  KL is measured over the *whole rollout*; once it exceeds the threshold, the policy takes no
  more steps in this update while the value function keeps training for all its epochs.
  One minibatch's KL is a noisy estimate of the policy's drift (64 samples of a heavy-tailed
  quantity); the full rollout's is not, and the critic has no reason to stop at all.
- ``"minibatch"`` (Stable-Baselines3's rule): each minibatch's KL is checked before its step,
  and the first one above the threshold ends the whole update, value function included.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from torch import Tensor

from gppo.choices import KLStopRule

KL_LIMIT_FACTOR = 1.5
"""The threshold is this many times ``target_kl`` (Spinning Up and SB3 both use 1.5)."""


def approx_kl(log_probs: Tensor, old_log_probs: Tensor) -> Tensor:
    """The low-variance estimator ``E[(r - 1) - log r]`` of KL(old || new), never negative.

    Args:
        log_probs: ``(B,)`` log pi_theta(a|s) under the current parameters.
        old_log_probs: ``(B,)`` log pi_old(a|s) recorded when the rollout was collected.

    Returns:
        A scalar tensor (Schulman, "Approximating KL divergence", 2020).
    """
    log_ratio = log_probs - old_log_probs
    return (log_ratio.exp() - 1.0 - log_ratio).mean()


@dataclass
class KLStop:
    """One update's early-stopping state; make a new one per update.

    Attributes:
        rule: ``"rollout"`` or ``"minibatch"`` (module docstring).
        target_kl: the target; ``None`` disables early stopping.
        policy_active: whether the policy still takes steps.
        policy_epochs: epochs in which the policy took steps, so far.
        rollout_kl: the last whole-rollout KL measured (``"rollout"`` rule), else NaN.
        ended: a minibatch exceeded the limit (``"minibatch"`` rule): the update is over.
    """

    rule: KLStopRule
    target_kl: float | None
    policy_active: bool = True
    policy_epochs: int = 0
    rollout_kl: float = field(default=float("nan"))
    ended: bool = False

    @property
    def limit(self) -> float | None:
        """The KL above which the policy stops (``None``: never)."""
        return None if self.target_kl is None else KL_LIMIT_FACTOR * self.target_kl

    @property
    def minibatch_limit(self) -> float | None:
        """The limit a minibatch's KL is checked against before its step (``minibatch`` rule)."""
        return self.limit if self.rule == "minibatch" else None

    def stop_update(self) -> None:
        """A minibatch exceeded the limit (``minibatch`` rule): nothing trains any more."""
        self.policy_active, self.ended = False, True

    def metrics(self, epochs: int, minibatches: int, policy_minibatches: int) -> dict[str, float]:
        """An update's step counts as metrics: ``epochs`` and ``minibatches`` the update took
        (value side), their policy counterparts, and ``rollout_kl`` when it was measured."""
        out = {
            "epochs": float(epochs),
            "policy_epochs": float(self.policy_epochs),
            "minibatches": float(minibatches),
            "policy_minibatches": float(policy_minibatches),
        }
        if self.rollout_kl == self.rollout_kl:  # measured (not NaN)
            out["rollout_kl"] = self.rollout_kl
        return out

    def end_epoch(self, measure_rollout_kl: Callable[[], float]) -> None:
        """Call after each epoch; measures the whole rollout's KL only when the rule needs it."""
        if not self.policy_active:
            return
        self.policy_epochs += 1
        if self.rule == "rollout" and self.limit is not None:
            self.rollout_kl = measure_rollout_kl()
            if self.rollout_kl > self.limit:
                self.policy_active = False
