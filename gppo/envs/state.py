"""The exact state of a synchronous vector env, to continue training bit for bit after a restart.

Per sub-env this is what the next steps depend on:

- MuJoCo tasks: the whole ``mjData`` (a copy through MuJoCo's own pickling), not only what
  ``mj_getState(mjSTATE_INTEGRATION)`` holds (qpos, qvel, activations, the solver's warm start):
  observations and rewards also read derived quantities that the last step left in ``mjData``
  (Humanoid-v5's centre of mass before a step, its ``cinert``/``cvel`` observation terms), and
  recomputing them with ``mj_forward`` would not give the same bits;
- classic-control tasks (Pendulum-v1): their ``state`` array and last action;
- the env's own random generator (the reset noise) and the time-limit counter.

Asynchronous vector envs keep their sub-envs in other processes, out of reach: checkpointing
them is refused with a clear message (use ``vectorization: sync``, the default).
"""

from __future__ import annotations

import io
import pickle
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium.vector import SyncVectorEnv, VectorEnv
from gymnasium.wrappers import TimeLimit

from gppo.errors import UsageError


class _MjDataUnpickler(pickle.Unpickler):
    """Unpickles MuJoCo's own ``MjData`` pickles and nothing else: a training-state file is
    data, and a crafted one must not run code (the rest of it loads with
    ``torch.load(weights_only=True)``)."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("mujoco._structs", "MjData"):
            return mujoco.MjData
        raise pickle.UnpicklingError(f"training state: refusing to load {module}.{name}")


def _time_limit(env: gym.Env[Any, Any]) -> TimeLimit[Any, Any] | None:
    """The TimeLimit wrapper in ``env``'s chain, if any."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            return env
        env = env.env
    return None


def _sub_envs(envs: VectorEnv[Any, Any, Any]) -> list[gym.Env[Any, Any]]:
    if not isinstance(envs, SyncVectorEnv):
        raise UsageError(
            "resumable training state needs a synchronous vector env (vectorization: sync): "
            "an asynchronous one keeps its environments in other processes"
        )
    return list(envs.envs)


def sub_env_state(env: gym.Env[Any, Any]) -> dict[str, Any]:
    """Everything one sub-env's future steps depend on, as tensors and plain values."""
    unwrapped = env.unwrapped
    limit = _time_limit(env)
    state: dict[str, Any] = {
        "elapsed_steps": None if limit is None else limit._elapsed_steps,
        "np_random": unwrapped.np_random.bit_generator.state,
    }
    data = getattr(unwrapped, "data", None)
    if isinstance(data, mujoco.MjData):
        state["mjdata"] = torch.frombuffer(bytearray(pickle.dumps(data)), dtype=torch.uint8)
    elif isinstance(classic := getattr(unwrapped, "state", None), np.ndarray):
        state["state"] = torch.from_numpy(np.array(classic))
        last_u = getattr(unwrapped, "last_u", None)
        state["last_u"] = None if last_u is None else float(np.asarray(last_u).reshape(()))
    else:
        raise UsageError(
            f"cannot capture the state of {unwrapped.spec.id if unwrapped.spec else unwrapped}: "
            "resumable training supports MuJoCo and classic-control tasks"
        )
    return state


def restore_sub_env_state(env: gym.Env[Any, Any], state: dict[str, Any]) -> None:
    """Put ``state`` (from :func:`sub_env_state` of the same task) back into ``env``."""
    unwrapped = env.unwrapped
    limit = _time_limit(env)
    if limit is not None:
        limit._elapsed_steps = state["elapsed_steps"]
    unwrapped.np_random.bit_generator.state = state["np_random"]
    if "mjdata" in state:
        saved = _MjDataUnpickler(io.BytesIO(state["mjdata"].numpy().tobytes())).load()
        mujoco.mj_copyData(unwrapped.data, unwrapped.model, saved)  # type: ignore[attr-defined]
    else:
        unwrapped.state = state["state"].numpy().copy()  # type: ignore[attr-defined]
        unwrapped.last_u = state["last_u"]  # type: ignore[attr-defined]


def vector_env_state(envs: VectorEnv[Any, Any, Any]) -> list[dict[str, Any]]:
    """The state of every sub-env of a synchronous vector env, in order."""
    return [sub_env_state(env) for env in _sub_envs(envs)]


def restore_vector_env_state(envs: VectorEnv[Any, Any, Any], states: list[dict[str, Any]]) -> None:
    """Restore every sub-env from :func:`vector_env_state`; the count must match."""
    subs = _sub_envs(envs)
    if len(subs) != len(states):
        raise UsageError(f"training state holds {len(states)} envs, the run has {len(subs)}")
    for env, state in zip(subs, states, strict=True):
        restore_sub_env_state(env, state)
