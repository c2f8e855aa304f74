"""How the engine reports progress: a plain callback protocol.

The engine never imports MLflow or Optuna; the study runner's tracker and the tuner's pruner are
just callables that take a :class:`Progress`. A callback may raise to stop training (Optuna's
``TrialPruned`` does); the exception propagates out of ``train``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from gppo.agent import Agent


@dataclass(frozen=True)
class Progress:
    """A report after one update (PPO/GPPO) or one reporting interval (DDPG).

    Attributes:
        env_steps: env steps taken so far, summed over parallel envs.
        episodes: training episodes completed so far.
        episode_returns, episode_lengths: the episodes completed since the last report, each with
            the env step at which it ended (``episode_steps``).
        metrics: scalars of this update: losses, KL, entropy, SPS, ...
        agent: the current agent, for callbacks that evaluate during training. Its networks are
            live: evaluate it, do not keep it.
    """

    env_steps: int
    episodes: int
    episode_returns: tuple[float, ...] = ()
    episode_lengths: tuple[int, ...] = ()
    episode_steps: tuple[int, ...] = ()
    metrics: Mapping[str, float] = field(default_factory=dict)
    agent: Agent | None = None


class ProgressCallback(Protocol):
    def __call__(self, progress: Progress, /) -> None: ...
