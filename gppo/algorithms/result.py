"""What a training run hands back: the agent and everything a checkpoint needs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from gppo.agent import Agent

if TYPE_CHECKING:
    from gppo.algorithms.training_state import EnvRun


@dataclass
class TrainResult:
    """The outcome of ``train``.

    Attributes:
        agent: acts with the final policy and frozen observation statistics.
        modules: every network by name (``policy``, ``value``; ``actor``, ``critic``, targets).
        optimizers: their optimisers by name, saved so that training could continue.
        extra_state: other state that the algorithm needs back, e.g. value-target statistics.
        env_steps, episodes: totals over the run.
        episode_returns, episode_lengths: every completed training episode, in order.
        numerics: how the run computed where a machine could change it, recorded with the run
            (GPPO: ``{"gradient_products": "bfloat16" | "float32"}``, see
            ``gppo.models.matmul_precision``).
    """

    agent: Agent
    modules: dict[str, nn.Module]
    optimizers: dict[str, torch.optim.Optimizer]
    env_steps: int
    episodes: int
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    extra_state: dict[str, Any] = field(default_factory=dict)
    numerics: dict[str, str] = field(default_factory=dict)

    @classmethod
    def of_run(
        cls,
        run: EnvRun,
        agent: Agent,
        modules: dict[str, nn.Module],
        optimizers: dict[str, torch.optim.Optimizer],
        extra_state: dict[str, Any] | None = None,
        numerics: dict[str, str] | None = None,
    ) -> TrainResult:
        """The result of a run that ended: its totals and episodes are read off ``run``."""
        return cls(
            agent=agent,
            modules=modules,
            optimizers=optimizers,
            env_steps=run.env_steps,
            episodes=run.tracker.count,
            episode_returns=run.returns,
            episode_lengths=run.lengths,
            extra_state=extra_state or {},
            numerics=numerics or {},
        )
