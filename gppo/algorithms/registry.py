"""The algorithms by name, and the one entry point that trains any of them.

An entry bundles an algorithm's config (``gppo.algorithms.catalogue``, where overrides are
checked against the config's fields: an unknown name or a value of the wrong type is a
:class:`UsageError`), a ``train`` function and a ``build_modules`` function (used to rebuild
networks from a checkpoint).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from gppo.agent import Policy
from gppo.algorithms import ddpg, gppo, ppo
from gppo.algorithms.budget import Budget
from gppo.algorithms.catalogue import CONFIGS, ConfigEntry, config_entry
from gppo.algorithms.progress import Progress, ProgressCallback
from gppo.algorithms.result import TrainResult
from gppo.algorithms.task import TrainingTask
from gppo.algorithms.training_state import Checkpointing
from gppo.envs.make import EnvSpec
from gppo.errors import NumericalError, UsageError

TrainFn = Callable[[Any, TrainingTask], TrainResult]
BuildFn = Callable[[Any, int, int], dict[str, nn.Module]]


@dataclass(frozen=True)
class AlgorithmEntry(ConfigEntry):
    """One registered algorithm: its config (:class:`~gppo.algorithms.catalogue.ConfigEntry`)
    and what trains it.

    Attributes:
        train: ``train(config, task) -> TrainResult``, ``task`` a
            :class:`~gppo.algorithms.task.TrainingTask`.
        build_modules: ``build_modules(config, obs_dim, act_dim) -> {name: module}``.
        make_policy: the acting network from the modules (PPO's ``policy``, DDPG's ``actor``,
            GPPO's model wrapped with its rollout cache).
    """

    train: TrainFn
    build_modules: BuildFn
    make_policy: Callable[[dict[str, nn.Module]], Policy]


def _module(name: str) -> Callable[[dict[str, nn.Module]], Policy]:
    def pick(modules: dict[str, nn.Module]) -> Policy:
        return modules[name]  # type: ignore[return-value]  # the module implements act()

    return pick


def _entry(
    name: str, train: TrainFn, build: BuildFn, policy: Callable[[dict[str, nn.Module]], Policy]
) -> AlgorithmEntry:
    config = CONFIGS[name]
    return AlgorithmEntry(name, config.config_cls, config.default_num_envs, train, build, policy)


ALGORITHMS: dict[str, AlgorithmEntry] = {
    "ppo": _entry("ppo", ppo.train, ppo.build_modules, _module("policy")),
    "ddpg": _entry("ddpg", ddpg.train, ddpg.build_modules, _module("actor")),
    "gppo": _entry("gppo", gppo.train, gppo.build_modules, gppo.make_policy),
}


def get_algorithm(name: str) -> AlgorithmEntry:
    """The registered algorithm called ``name``; a UsageError lists the known ones."""
    config_entry(name)  # the one message for an unknown name
    return ALGORITHMS[name]


def check_device(device: str) -> None:
    """Refuse a device torch cannot name, one these trainers do not run on (they run on
    ``cpu`` and ``cuda``), and a CUDA device this machine does not have.

    Raises:
        UsageError: one line naming the device.
    """
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise UsageError(f"device {device!r}: not a device name (cpu, cuda, cuda:0, ...)") from None
    if parsed.type not in ("cpu", "cuda"):
        raise UsageError(f"device {device!r}: training runs on cpu or cuda, not {parsed.type}")
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise UsageError(f"device {device!r} asked for, but this machine has no CUDA device")
        if parsed.index is not None and parsed.index >= count:
            raise UsageError(f"device {device!r}: this machine has CUDA devices 0-{count - 1}")


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, which containers and Slurm set)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_threads(threads: int | None) -> None:
    """Refuse more torch threads than this process has CPUs: past that they only contend, and
    past a few thousand OpenMP cannot make them (torch dies with a segmentation fault).

    Raises:
        UsageError: one line with the number of CPUs.
    """
    if threads is None:
        return
    cpus = usable_cpus()
    if not 1 <= threads <= cpus:
        raise UsageError(f"{threads} torch threads asked for; this process may use 1-{cpus} CPUs")


def train(
    algorithm: str,
    env: EnvSpec,
    seed: int,
    budget: Budget,
    overrides: Mapping[str, Any] | None = None,
    callback: ProgressCallback | None = None,
    device: str = "cpu",
    threads: int | None = 1,
    checkpointing: Checkpointing | None = None,
) -> tuple[Any, TrainResult]:
    """Train a registered algorithm with ``overrides`` on its defaults: the engine's entry point
    for a caller that holds hyperparameters by name (a benchmark, a test).

    Args:
        algorithm: registry name (``gppo``, ``ppo``, ``ddpg``).
        overrides: hyperparameters by field name.
        env, seed, budget, callback, device, threads, checkpointing: as for
            :func:`train_config`.

    Returns:
        ``(config, result)``: the resolved config and the training result.
    """
    config = get_algorithm(algorithm).make_config(overrides)
    result = train_config(
        algorithm, config, env, seed, budget, callback, device, threads, checkpointing
    )
    return config, result


def train_config(
    algorithm: str,
    config: Any,
    env: EnvSpec,
    seed: int,
    budget: Budget,
    callback: ProgressCallback | None = None,
    device: str = "cpu",
    threads: int | None = 1,
    checkpointing: Checkpointing | None = None,
) -> TrainResult:
    """Train a registered algorithm with its resolved config: the one place that trains.

    Args:
        algorithm: registry name (``gppo``, ``ppo``, ``ddpg``).
        config: the algorithm's frozen config dataclass, resolved (``make_config``).
        env: what to train on; its ``num_envs`` is used as given.
        seed: the one seed of the run (network init, action noise, minibatches, env resets).
        budget: env steps or episodes.
        callback: receives :class:`~gppo.algorithms.progress.Progress` reports.
        device: ``cpu`` (default) or a CUDA device where one is present.
        threads: torch intra-op threads; one per training process is fastest for these small
            networks (two made a small-MLP PPO ~4.5x slower here, docs/design.md). ``None`` leaves
            torch's setting alone.
        checkpointing: save the resumable training state on a schedule and/or resume from
            one (:class:`~gppo.algorithms.training_state.Checkpointing`).

    Raises:
        UsageError: ``config`` is not ``algorithm``'s, or the device or threads cannot be had.
    """
    entry = get_algorithm(algorithm)
    check_config(entry, config)
    check_device(device)
    check_threads(threads)
    if threads is not None:
        torch.set_num_threads(threads)
    # Kernel values far from the inducing points underflow into float32 denormals, whose
    # arithmetic is ~100x slower on x86; they carry no information at these scales.
    torch.set_flush_denormal(True)

    def checked(progress: Progress) -> None:
        # Every algorithm, whatever made the NaN (an lr of 1e30, a reward that overflows):
        # a run that diverged fails here, instead of training and evaluating a NaN policy.
        if progress.agent is not None and isinstance(progress.agent.policy, nn.Module):
            require_finite({"policy": progress.agent.policy}, f"by env step {progress.env_steps:,}")
        if callback is not None:
            callback(progress)

    result = entry.train(config, TrainingTask(env, seed, budget, checked, device, checkpointing))
    require_finite(result.modules, "by the end of training")
    return result


def check_config(entry: ConfigEntry, config: Any) -> None:
    """Refuse a config that is not an instance of ``entry``'s config class.

    Raises:
        UsageError: naming the algorithm and the config's type.
    """
    if not isinstance(config, entry.config_cls):
        raise UsageError(
            f"{entry.name} trains with a {entry.config_cls.__name__}, not a {type(config).__name__}"
        )


def require_finite(modules: Mapping[str, nn.Module], when: str) -> None:
    """Raise :class:`~gppo.errors.NumericalError` naming the first parameter of ``modules`` that
    holds a NaN or an infinity (``when``: ``by env step 4,096``, for the message)."""
    for name, module in modules.items():
        for part, param in module.named_parameters():
            if not bool(torch.isfinite(param).all()):
                raise NumericalError(
                    f"training diverged {when}: parameter {name}.{part} is not finite"
                )
