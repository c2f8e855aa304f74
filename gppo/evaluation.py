"""N-episode evaluation of an agent on the training env or any perturbed variant."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from gppo.agent import Agent
from gppo.envs.make import EnvSpec, make_vector_env
from gppo.errors import UsageError


@dataclass(frozen=True)
class EvalResult:
    """Per-episode outcomes of one evaluation.

    Attributes:
        returns: ``(episodes,)`` float64 undiscounted returns, in sub-env order.
        lengths: ``(episodes,)`` int64 episode lengths.
        env: the env (and perturbation) evaluated on.
        deterministic: whether actions were the policy's mean / ``mu(s)``.
    """

    returns: np.ndarray
    lengths: np.ndarray
    env: EnvSpec
    deterministic: bool

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())


def evaluate(
    agent: Agent,
    env: EnvSpec,
    episodes: int = 100,
    deterministic: bool = True,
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
        deterministic: act with the mean action (True) or sample from the policy (False).
        seed: seeds the env resets and the action sampling.
    """
    if episodes < 1:
        raise UsageError(f"evaluation needs at least one episode, got {episodes}")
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
    running_return = np.zeros(n)
    running_length = np.zeros(n, dtype=np.int64)
    try:
        obs, _ = envs.reset(seed=seed)
        while any(len(r) < t for r, t in zip(returns, targets, strict=True)):
            actions = agent.act(obs, deterministic=deterministic, generator=generator)
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            running_return += rewards
            running_length += 1
            for i in np.flatnonzero(terminated | truncated):
                if len(returns[i]) < targets[i]:
                    returns[i].append(float(running_return[i]))
                    lengths[i].append(int(running_length[i]))
                running_return[i] = 0.0
                running_length[i] = 0
    finally:
        envs.close()
    return EvalResult(
        returns=np.array([x for r in returns for x in r], dtype=np.float64),
        lengths=np.array([x for ln in lengths for x in ln], dtype=np.int64),
        env=env,
        deterministic=deterministic,
    )
