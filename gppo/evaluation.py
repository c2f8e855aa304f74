"""N-episode evaluation of an agent on the training env or any perturbed variant."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, get_args

import numpy as np
import torch

from gppo.agent import Agent
from gppo.choices import ActionMode
from gppo.envs.make import EnvSpec, make_vector_env
from gppo.errors import UsageError


@dataclass(frozen=True)
class EvalResult:
    """Per-episode outcomes of one evaluation.

    Attributes:
        returns: ``(episodes,)`` float64 undiscounted returns, in sub-env order.
        lengths: ``(episodes,)`` int64 episode lengths.
        env: the env (and perturbation) evaluated on.
        mode: how the policy acted (:data:`gppo.choices.ActionMode`): its mean action, a
            draw as in training, or a draw by the GPPO authors' sampler.
        distances: ``(episodes,)`` float64 forward distance travelled: the task's reported
            ``x_position`` at the episode's end minus at its start (locomotion tasks: a policy
            that stands still scores the alive bonus with a distance near 0); NaN for tasks
            that report no ``x_position``.
    """

    returns: np.ndarray
    lengths: np.ndarray
    env: EnvSpec
    mode: ActionMode
    distances: np.ndarray

    @property
    def deterministic(self) -> bool:
        """Whether the policy acted with its mean action."""
        return self.mode == "mean"

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())

    @property
    def distance_mean(self) -> float:
        """Mean forward distance per episode; NaN for tasks without ``x_position``."""
        return float(self.distances.mean())


#: Every :data:`~gppo.choices.ActionMode`, in the order documented there.
ACTION_MODES: tuple[ActionMode, ...] = get_args(ActionMode)

#: The columns of an evaluation's per-episode table (``evaluation.csv`` of runs and cells).
EPISODE_TABLE_COLUMNS = ("perturbation", "episode", "return", "length", "distance")


def episode_table(results: Sequence[EvalResult]) -> list[tuple[str, int, float, int, float]]:
    """One row per episode of every result, in order: :data:`EPISODE_TABLE_COLUMNS`.

    ``distance`` is the forward distance (NaN for tasks without ``x_position``), so a table
    shows beside each return whether the policy moved or stood still.
    """
    return [
        (str(res.env.perturbation), i, float(r), int(n), float(x))
        for res in results
        for i, (r, n, x) in enumerate(zip(res.returns, res.lengths, res.distances, strict=True))
    ]


def evaluate(
    agent: Agent,
    env: EnvSpec,
    episodes: int = 100,
    mode: ActionMode = "mean",
    seed: int = 0,
) -> EvalResult:
    """Run ``episodes`` complete episodes and return their returns and lengths.

    Episodes run on ``min(env.num_envs, episodes)`` parallel copies, each assigned a fixed share
    of the episodes in advance: taking "the first N to finish" from parallel envs would favour
    short episodes and bias the estimate. The agent's normaliser is not updated.

    Args:
        agent: a trained agent (from ``train`` or a checkpoint).
        env: the env to evaluate on, for example
            ``spec.with_perturbation(parse_perturbation("gravity=moon"))``.
        episodes: number of complete episodes.
        mode: act with the mean action (``mean``), a draw as in training (``sampled``) or a
            draw by the GPPO authors' sampler (``authors``); :data:`gppo.choices.ActionMode`.
        seed: seeds the env resets and the action sampling.
    """
    if episodes < 1:
        raise UsageError(f"evaluation needs at least one episode, got {episodes}")
    if mode not in ACTION_MODES:
        raise UsageError(f"evaluation mode {mode!r}: choose one of {', '.join(ACTION_MODES)}")
    # As in training (gppo.algorithms.train): a GPPO agent's kernel values underflow into
    # float32 denormals, ~100x slower on x86; an agent loaded from a checkpoint in a fresh
    # process would otherwise act at that speed.
    torch.set_flush_denormal(True)
    n = min(env.num_envs, episodes)
    envs = make_vector_env(replace(env, num_envs=n))
    targets = np.full(n, episodes // n)
    targets[: episodes % n] += 1
    generator = torch.Generator(agent.device).manual_seed(seed)
    returns: list[list[float]] = [[] for _ in range(n)]
    lengths: list[list[int]] = [[] for _ in range(n)]
    distances: list[list[float]] = [[] for _ in range(n)]
    running_return = np.zeros(n)
    running_length = np.zeros(n, dtype=np.int64)
    try:
        obs, info = envs.reset(seed=seed)
        start_x = _x_positions(info, n)
        while any(len(r) < t for r, t in zip(returns, targets, strict=True)):
            actions = agent.act(obs, mode, generator)
            obs, rewards, terminated, truncated, info = envs.step(actions)
            running_return += rewards
            running_length += 1
            done = terminated | truncated
            if not done.any():
                continue
            # SAME_STEP autoreset: the finished episodes' last infos are in final_info, and
            # the top-level info of a done env is its new episode's reset info.
            end_x = _x_positions(info.get("final_info", {}), n)
            for i in np.flatnonzero(done):
                if len(returns[i]) < targets[i]:
                    returns[i].append(float(running_return[i]))
                    lengths[i].append(int(running_length[i]))
                    distances[i].append(float(end_x[i] - start_x[i]))
                running_return[i] = 0.0
                running_length[i] = 0
            start_x = np.where(done, _x_positions(info, n), start_x)
    finally:
        envs.close()
    return EvalResult(
        returns=np.array([x for r in returns for x in r], dtype=np.float64),
        lengths=np.array([x for ln in lengths for x in ln], dtype=np.int64),
        env=env,
        mode=mode,
        distances=np.array([x for d in distances for x in d], dtype=np.float64),
    )


def _x_positions(info: dict[str, Any], n: int) -> np.ndarray:
    """``(n,)`` the sub-envs' reported ``x_position`` (NaN where a task reports none)."""
    x = info.get("x_position")
    if x is None:
        return np.full(n, np.nan)
    return np.where(info["_x_position"], np.asarray(x, dtype=np.float64), np.nan)
