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

:func:`kl_stopped_epochs` is the epoch walk of an update under either rule, written once for
PPO and GPPO; each passes it the gradients of its own loss.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from gppo.algorithms.buffers import epoch_minibatches
from gppo.choices import KLStopRule
from gppo.models.flat import clip_grad_norm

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


class MinibatchStep(NamedTuple):
    """One minibatch of an update, as :func:`kl_stopped_epochs` hands it to the gradients.

    Attributes:
        indices: ``(B,)`` int64 rows of the flattened rollout.
        policy_active: whether the policy steps on it (else only the value side does).
        kl_limit: the limit the minibatch's approximate KL is checked against before a policy
            step (the ``minibatch`` rule), else ``None``.
        epoch: the epoch it belongs to, from 0.
        number: minibatches stepped before it in this update.
    """

    indices: Tensor
    policy_active: bool
    kl_limit: float | None
    epoch: int
    number: int


#: A minibatch's loss terms, its gradients written into the parameters' ``.grad``; ``None``,
#: before any gradient is taken, when its approximate KL is above ``step.kl_limit``.
MinibatchGrads = Callable[[MinibatchStep], Mapping[str, Tensor | float] | None]


def kl_stopped_epochs(
    stop: KLStop,
    epochs: int,
    num_data: int,
    minibatch_size: int,
    rng: np.random.Generator,
    grads: MinibatchGrads,
    optimizers: Mapping[str, torch.optim.Optimizer],
    max_grad_norm: float | None,
    measure_rollout_kl: Callable[[], float],
    check: Callable[[list[Tensor]], None] | None = None,
) -> dict[str, float]:
    """The epochs of a PPO-style update under ``stop``'s rule, shared by PPO and GPPO.

    Each epoch walks a fresh permutation of the ``num_data`` rollout rows in minibatches; for
    each, ``grads`` computes the loss and writes its gradients (the policy's only while the
    policy is active), the stepped parameters are clipped jointly to ``max_grad_norm`` (as one
    optimiser over both would clip), the policy's optimiser steps while the policy is active and
    the value's always. After each epoch ``stop`` decides whether the policy goes on
    (:meth:`KLStop.end_epoch`); a ``None`` from ``grads`` ends the whole update.

    Args:
        optimizers: ``policy`` and ``value``, each over one flat parameter (``gppo.models.flat``).
        check: called with the stepped parameters after each step (GPPO names a non-finite one).

    Returns:
        Each term's mean over the minibatches that produced it, then the step counts of
        :meth:`KLStop.metrics`.
    """
    policy_params = optimizers["policy"].param_groups[0]["params"]
    value_params = optimizers["value"].param_groups[0]["params"]
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    minibatches, policy_minibatches, epochs_begun = 0, 0, 0
    for epoch in range(epochs):
        for indices in epoch_minibatches(num_data, minibatch_size, rng):
            policy_active = stop.policy_active
            limit = stop.minibatch_limit if policy_active else None
            terms = grads(MinibatchStep(indices, policy_active, limit, epoch, minibatches))
            if terms is None:  # SB3's rule: the whole update ends here
                stop.stop_update()
                break
            stepped = policy_params + value_params if policy_active else value_params
            if max_grad_norm is not None:
                clip_grad_norm(stepped, max_grad_norm)
            if policy_active:
                optimizers["policy"].step()
            optimizers["value"].step()
            if check is not None:
                check(stepped)
            for key, value in terms.items():
                number = value.item() if isinstance(value, Tensor) else value
                sums[key] = sums.get(key, 0.0) + number
                counts[key] = counts.get(key, 0) + 1
            minibatches, epochs_begun = minibatches + 1, epoch + 1
            policy_minibatches += int(policy_active)
        if stop.ended:
            break
        stop.end_epoch(measure_rollout_kl)
    means = {key: total / counts[key] for key, total in sums.items()}
    return means | stop.metrics(epochs_begun, minibatches, policy_minibatches)
