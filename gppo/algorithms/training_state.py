"""Resumable training: when a run hands out its state, and the parts every algorithm saves.

A run's *training state* is everything its future depends on: networks, optimisers, the
observation normaliser and value scale, every random generator, the counters and finished
episodes, the replay buffer (DDPG) and the vector env's exact state (``gppo.envs.state``). A run
started again from it continues exactly as the uninterrupted run would have: same actions, same
updates, same episodes, bit for bit (wall-clock metrics such as ``sps`` aside).

The state is a dict of tensors and plain values that ``torch.save`` writes and
``torch.load(weights_only=True)`` reads (``gppo.checkpoint.save_training_state``). States are
taken only at iteration boundaries (after the progress callback), where nothing is half done.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import nn

from gppo.envs.episodes import EpisodeTracker
from gppo.envs.make import EnvSpec
from gppo.envs.normalization import ObservationNormalizer
from gppo.envs.state import restore_vector_env_state, vector_env_state
from gppo.errors import UsageError

STATE_FORMAT = 1

#: Receives a training state; it must serialise it before returning (the state holds live
#: tensors that training goes on changing).
SaveState = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Checkpointing:
    """How a run saves its resumable state, and the state it starts from.

    Attributes:
        save: called with the training state when one is due; ``None``: never saved.
        every_steps: env steps between saves (a save happens at the first iteration boundary
            at or after each interval).
        every_seconds: also save when this much training wall time has passed since the last
            save; ``None``: by steps only.
        resume_from: a state handed to ``save`` by an earlier run of the same algorithm,
            config, env and seed; the run continues from it.
    """

    save: SaveState | None = None
    every_steps: int = 50_000
    every_seconds: float | None = 300.0
    resume_from: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.every_steps <= 0:
            raise ValueError(f"checkpoint every_steps must be positive, got {self.every_steps}")
        if self.every_seconds is not None and self.every_seconds <= 0:
            raise ValueError(f"checkpoint every_seconds must be positive, got {self.every_seconds}")


class Checkpointer:
    """Decides when a run's state is due and hands it to ``save`` (see :class:`Checkpointing`).

    Args:
        checkpointing: the schedule and the save function (``None``: a no-op checkpointer).
        capture: returns the current training state.
        env_steps: the run's env steps now (0, or where a resumed run starts).
    """

    def __init__(
        self,
        checkpointing: Checkpointing | None,
        capture: Callable[[], dict[str, Any]],
        env_steps: int,
    ) -> None:
        self.checkpointing = checkpointing
        self.capture = capture
        self.last_steps = env_steps
        self.last_time = time.perf_counter()
        self.saves = 0

    def maybe_save(self, env_steps: int) -> bool:
        """Save if due; returns whether it saved."""
        cp = self.checkpointing
        if cp is None or cp.save is None:
            return False
        due = env_steps - self.last_steps >= cp.every_steps
        if cp.every_seconds is not None:
            due = due or time.perf_counter() - self.last_time >= cp.every_seconds
        if not due:
            return False
        cp.save(self.capture())
        self.last_steps, self.last_time = env_steps, time.perf_counter()
        self.saves += 1
        return True


def header(algorithm: str, config: Any, env: EnvSpec, seed: int, env_steps: int) -> dict[str, Any]:
    """What identifies the run a state belongs to, and how far it got."""
    return {
        "format": STATE_FORMAT,
        "algorithm": algorithm,
        "config": _plain(dataclasses.asdict(config)),
        "env": {
            "env_id": env.env_id,
            "perturbation": str(env.perturbation),
            "num_envs": env.num_envs,
        },
        "seed": seed,
        "env_steps": env_steps,
    }


def check_resumable(
    state: dict[str, Any], algorithm: str, config: Any, env: EnvSpec, seed: int
) -> None:
    """Raise :class:`UsageError` naming the first difference if ``state`` is not this run's."""
    if state.get("format") != STATE_FORMAT:
        raise UsageError(f"training state format {state.get('format')!r} is not supported")
    mine = header(algorithm, config, env, seed, 0)
    # A field added after the state was written is missing from it; the state computed as that
    # field's value in ADDED_LATER does (registry.hashed_config), so it reads as that value.
    later: Mapping[str, Any] = getattr(type(config), "ADDED_LATER", {})
    state = {**state, "config": {**_plain(dict(later)), **state["config"]}}
    for key in ("algorithm", "env", "seed", "config"):
        if state[key] != mine[key]:
            if key == "config":
                diff = sorted(k for k in mine[key] if state[key].get(k) != mine[key][k])
                raise UsageError(
                    f"training state was written with another config ({', '.join(diff)} differ)"
                )
            raise UsageError(
                f"training state belongs to another run: its {key} is {state[key]!r}, "
                f"this run's is {mine[key]!r}"
            )


def _plain(value: Any) -> Any:
    """Tuples as lists (a config's widths), so that a state compares equal after a reload."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def rng_state(generator: torch.Generator, rng: np.random.Generator) -> dict[str, Any]:
    """The run's torch generator, NumPy generator and torch's global generator."""
    return {
        "torch": generator.get_state(),
        "numpy": rng.bit_generator.state,
        "torch_global": torch.get_rng_state(),
    }


def restore_rng_state(
    state: dict[str, Any], generator: torch.Generator, rng: np.random.Generator
) -> None:
    generator.set_state(state["torch"])
    rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch_global"])


def networks_state(
    modules: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer]
) -> dict[str, Any]:
    return {
        "modules": {name: m.state_dict() for name, m in modules.items()},
        "optimizers": {name: o.state_dict() for name, o in optimizers.items()},
    }


def restore_networks(
    state: dict[str, Any],
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer],
) -> None:
    # In place: parameters are views of flat tensors (gppo.models.flat) that must stay so.
    for name, module in modules.items():
        module.load_state_dict(state["modules"][name])
    for name, optimizer in optimizers.items():
        optimizer.load_state_dict(state["optimizers"][name])


def arrays_to_tensors(state: Any) -> Any:
    """NumPy arrays -> tensors, recursively (``weights_only`` loading accepts tensors)."""
    if isinstance(state, np.ndarray | np.generic):
        return torch.from_numpy(np.array(state))
    if isinstance(state, dict):
        return {k: arrays_to_tensors(v) for k, v in state.items()}
    return state


def tensors_to_arrays(state: Any) -> Any:
    if isinstance(state, torch.Tensor):
        return state.numpy()
    if isinstance(state, dict):
        return {k: tensors_to_arrays(v) for k, v in state.items()}
    return state


@dataclass
class EnvRun:
    """The env side of a training run: what persists between its steps.

    Attributes:
        envs: the (synchronous) vector env.
        obs: ``(N, obs_dim)`` the current raw observations.
        env_steps: env steps taken so far (all sub-envs).
        normalizer: the observation normaliser.
        tracker: per-sub-env running returns and lengths, and the episode count.
        returns, lengths: every finished (and drained) episode so far, in order.
    """

    envs: VectorEnv[Any, Any, Any]
    obs: np.ndarray
    env_steps: int
    normalizer: ObservationNormalizer
    tracker: EpisodeTracker
    returns: list[float] = dataclasses.field(default_factory=list)
    lengths: list[int] = dataclasses.field(default_factory=list)
    #: Wall clock and env-step count at the start or resumption: throughput counts this
    #: process's steps only.
    started: float = dataclasses.field(default_factory=time.perf_counter, init=False, repr=False)
    started_steps: int = dataclasses.field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self.started_steps = self.env_steps

    @property
    def sps(self) -> float:
        """Env steps per second since the run started or resumed (wall clock)."""
        steps = self.env_steps - self.started_steps
        return steps / max(time.perf_counter() - self.started, 1e-9)

    def state_dict(self) -> dict[str, Any]:
        return {
            "obs": torch.from_numpy(self.obs.copy()),
            "env_steps": self.env_steps,
            "normalizer": arrays_to_tensors(self.normalizer.state_dict()),
            "tracker": arrays_to_tensors(self.tracker.state_dict()),
            "returns": list(self.returns),
            "lengths": list(self.lengths),
            "envs": vector_env_state(self.envs),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.obs = state["obs"].numpy().copy()
        self.env_steps = int(state["env_steps"])
        self.normalizer.load_state_dict(tensors_to_arrays(state["normalizer"]))
        self.tracker.load_state_dict(tensors_to_arrays(state["tracker"]))
        self.returns[:] = state["returns"]
        self.lengths[:] = state["lengths"]
        restore_vector_env_state(self.envs, state["envs"])
        self.started, self.started_steps = time.perf_counter(), self.env_steps


class Stateful(Protocol):
    """Anything whose state a training state carries (a value scale, a replay buffer)."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass
class RunParts:
    """The learner side of a run, whose state is saved beside the env side (:class:`EnvRun`).

    Attributes:
        modules, optimizers: the networks and their optimisers, by name.
        generator, rng: the run's torch and NumPy generators.
        others: anything else with a state, by name (value scale, replay buffer, counters).
    """

    modules: dict[str, nn.Module]
    optimizers: dict[str, torch.optim.Optimizer]
    generator: torch.Generator
    rng: np.random.Generator
    others: dict[str, Stateful] = dataclasses.field(default_factory=dict)


def start_checkpointer(
    identity: tuple[str, Any, EnvSpec, int],
    parts: RunParts,
    env_run: EnvRun,
    checkpointing: Checkpointing | None,
) -> Checkpointer:
    """Resume the run from ``checkpointing.resume_from`` if given, and return its checkpointer.

    Args:
        identity: ``(algorithm, config, env, seed)`` of the run, checked against the state's.
        parts, env_run: everything the state holds; restored in place when resuming.
        checkpointing: the schedule and state to resume from (``None``: neither).

    Raises:
        UsageError: the state to resume from belongs to another run.
    """
    algorithm, config, env, seed = identity

    def capture() -> dict[str, Any]:
        return {
            **header(algorithm, config, env, seed, env_run.env_steps),
            **networks_state(parts.modules, parts.optimizers),
            "rng": rng_state(parts.generator, parts.rng),
            "others": {name: arrays_to_tensors(o.state_dict()) for name, o in parts.others.items()},
            "env_run": env_run.state_dict(),
        }

    state = checkpointing.resume_from if checkpointing is not None else None
    if state is not None:
        check_resumable(state, algorithm, config, env, seed)
        restore_networks(state, parts.modules, parts.optimizers)
        restore_rng_state(state["rng"], parts.generator, parts.rng)
        for name, other in parts.others.items():
            other.load_state_dict(tensors_to_arrays(state["others"][name]))
        env_run.load_state_dict(state["env_run"])
    return Checkpointer(checkpointing, capture, env_run.env_steps)
