"""What an algorithm's ``train`` is asked to do: the same record for PPO, GPPO and DDPG.

The registry (:func:`gppo.algorithms.registry.train_config`) builds one per run and hands it,
with the algorithm's resolved config, to the algorithm's ``train(config, task)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gppo.algorithms.budget import Budget
from gppo.algorithms.progress import ProgressCallback
from gppo.algorithms.training_state import Checkpointing
from gppo.envs.make import EnvSpec


@dataclass(frozen=True)
class TrainingTask:
    """Train on ``env`` (its ``num_envs`` as given) from the one ``seed`` until ``budget`` is
    spent, on ``device``.

    Attributes:
        env: the training env (dynamics, parallel copies).
        seed: the run's one seed (network init, action noise, minibatches, env resets).
        budget: env steps or episodes.
        callback: hears each report (:class:`~gppo.algorithms.progress.Progress`); ``None``:
            nobody listens.
        device: where the networks train (``cpu``, or a CUDA device where one is present).
        checkpointing: saves the resumable training state on its schedule and/or resumes from
            one (:mod:`gppo.algorithms.training_state`); ``None``: neither.
    """

    env: EnvSpec
    seed: int
    budget: Budget
    callback: ProgressCallback | None = None
    device: torch.device | str = "cpu"
    checkpointing: Checkpointing | None = None
