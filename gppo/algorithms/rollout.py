"""The on-policy env loop shared by PPO and GPPO: act, step, record, bootstrap truncations.

PPO and GPPO each own their training loop (rollout, GAE, epochs, report); what they share of it
is here (:class:`EnvLoop`: the env side and the collection of a rollout), in
``gppo.algorithms.early_stopping`` (the update's epoch walk) and in ``gppo.algorithms.reporting``
(what happens after an update).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import Tensor

from gppo.agent import ActionScaler
from gppo.algorithms.budget import Budget
from gppo.algorithms.buffers import Rollout
from gppo.algorithms.training_state import EnvRun
from gppo.choices import ActionHandling, Truncation
from gppo.envs.episodes import EpisodeTracker
from gppo.envs.make import EnvSpec, final_observations, make_vector_env, space_dims
from gppo.envs.normalization import ObservationNormalizer

#: ``(N, obs_dim)`` normalised obs -> canonical actions ``(N, act_dim)``, their log-probs
#: ``(N,)`` and state values ``(N,)`` in return units (de-normalised).
PolicyStep = Callable[[Tensor], tuple[Tensor, Tensor, Tensor]]
#: ``(B, obs_dim)`` normalised obs -> values ``(B,)`` in return units.
ValueFn = Callable[[Tensor], Tensor]


class EnvLoop(EnvRun):
    """A vector env being stepped for training, with the state that persists across rollouts.

    Holds the current raw observations, the observation normaliser (updated as observations
    arrive, as VecNormalize does), the episode tracker, the env-step counter and the finished
    episodes (:class:`~gppo.algorithms.training_state.EnvRun`, whose state it saves).
    """

    def __init__(
        self,
        envs: VectorEnv[Any, Any, Any],
        normalizer: ObservationNormalizer,
        scaler: ActionScaler,
        seed: int,
        device: torch.device,
    ) -> None:
        obs, _ = envs.reset(seed=seed)
        super().__init__(envs, obs, 0, normalizer, EpisodeTracker(envs.num_envs))
        self.scaler = scaler
        self.device = device
        self.num_envs = envs.num_envs
        self.obs_dim, self.act_dim = space_dims(envs)

    @classmethod
    def open(
        cls,
        env: EnvSpec,
        seed: int,
        normalize_obs: bool,
        device: torch.device,
        action_handling: ActionHandling = "scaled",
    ) -> EnvLoop:
        """Make the vector env of ``env``, its normaliser and action map, and reset it."""
        envs = make_vector_env(env)
        space = envs.single_action_space
        normalizer = ObservationNormalizer(space_dims(envs)[0], enabled=normalize_obs)
        scaler = ActionScaler(space.low, space.high, action_handling)  # type: ignore[attr-defined]  # a Box
        return cls(envs, normalizer, scaler, seed, device)

    def rollout_length(self, budget: Budget, rollout_steps: int) -> int:
        """Rows per env of the next rollout: ``rollout_steps``, the last one shortened so that a
        step budget is met exactly (an episode budget is checked between rollouts)."""
        left = budget.steps_left(self.env_steps)
        if left is None:
            return rollout_steps
        return min(rollout_steps, math.ceil(left / self.num_envs))

    def _normalised(self, raw: np.ndarray) -> Tensor:
        return torch.from_numpy(self.normalizer(raw)).to(self.device)

    @torch.no_grad()
    def collect(
        self,
        rollout: Rollout,
        steps: int,
        policy: PolicyStep,
        value: ValueFn,
        truncation: Truncation = "bootstrap",
    ) -> int:
        """Fill the first ``steps`` rows of ``rollout``; returns env steps taken (steps * N).

        ``next_values`` is the value of the true next state: the next row's state within an
        episode, the last observation of an episode that was truncated, and the current state
        after the final row (the bootstrap for GAE). With ``truncation="terminate"`` a
        time-limit truncation is treated as a termination instead: its next value stays 0,
        as in the GPPO authors' code (``rollout.terminated`` still records only the env's own
        terminations).
        """
        for t in range(steps):
            self.normalizer.update(self.obs)
            obs_t = self._normalised(self.obs)
            actions, log_probs, values = policy(obs_t)
            actions_np = actions.cpu().numpy()
            next_obs, rewards, terminated, truncated, info = self.envs.step(
                self.scaler.to_env(actions_np)
            )
            done = terminated | truncated
            rollout.obs[t] = obs_t.cpu().numpy()
            rollout.actions[t] = actions_np
            rollout.log_probs[t] = log_probs.cpu().numpy()
            rollout.values[t] = values.cpu().numpy()
            rollout.rewards[t] = rewards
            rollout.terminated[t] = terminated
            rollout.done[t] = done
            self.env_steps += self.num_envs
            self.tracker.step(rewards, done, self.env_steps)
            rollout.next_values[t] = 0.0  # stays 0 where terminated: nothing to bootstrap
            if t > 0:
                rollout.next_values[t - 1] = np.where(
                    rollout.done[t - 1], rollout.next_values[t - 1], rollout.values[t]
                )
            if truncation == "bootstrap" and truncated.any():
                # Bootstrap from the episode's real last state (Gymnasium 1.x, SAME_STEP mode).
                last = final_observations(next_obs, truncated, info)[truncated]
                rollout.next_values[t][truncated] = value(self._normalised(last)).cpu().numpy()
            self.obs = next_obs
        tail = value(self._normalised(self.obs)).cpu().numpy()
        last = steps - 1
        rollout.next_values[last] = np.where(rollout.done[last], rollout.next_values[last], tail)
        return steps * self.num_envs
