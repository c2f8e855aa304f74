"""Generalised Advantage Estimation with correct handling of termination and truncation."""

from __future__ import annotations

import numpy as np


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    done: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and value targets by GAE(gamma, lambda) (Schulman et al. 2016, eq. 16).

    All arrays are ``(T, N)``: T steps of N parallel envs.

    Args:
        rewards: ``r_t``.
        values: ``V(s_t)``.
        next_values: ``V(s_{t+1})`` of the *true* next state: for a step that ended an episode by
            truncation this is the value of the episode's last observation, not of the reset one.
        terminated: the episode ended in a terminal state at t: nothing to bootstrap.
        done: terminated or truncated at t: the advantage recursion does not cross into the
            next episode.

    Returns:
        ``(advantages, returns)``, both ``(T, N)`` float32, with ``returns = advantages + values``.

    ``delta_t = r_t + gamma * (1 - terminated_t) * V(s_{t+1}) - V(s_t)`` and
    ``A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1}``: a truncated step still bootstraps
    from its next state (time limits are not part of the MDP), but starts a fresh recursion.
    """
    not_terminal = 1.0 - terminated.astype(np.float64)
    not_done = 1.0 - done.astype(np.float64)
    deltas = rewards + gamma * not_terminal * next_values - values
    advantages = np.zeros(rewards.shape, dtype=np.float64)
    running = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_done[t] * running
        advantages[t] = running
    returns = advantages + values
    return advantages.astype(np.float32), returns.astype(np.float32)
