"""One conformance suite for every registered algorithm, plus the on-policy env loop.

Each algorithm trains briefly on Pendulum-v1 (200-step episodes, truncation only) with the tiny
overrides of ``conftest.py``: the run must spend its budget exactly, be bit-for-bit reproducible
from its seed, report progress, and survive a checkpoint round trip unchanged.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import Tensor

from gppo.agent import ActionScaler
from gppo.algorithms import ALGORITHMS, Budget, Progress, TrainResult, get_algorithm, train
from gppo.algorithms.buffers import Rollout
from gppo.algorithms.rollout import EnvLoop
from gppo.checkpoint import load_checkpoint, save_checkpoint
from gppo.choices import ActionMode
from gppo.envs import EnvSpec, ObservationNormalizer, make_env, make_vector_env
from gppo.errors import UsageError
from gppo.evaluation import evaluate

NAMES = sorted(ALGORITHMS)
SEED = 3
TinyTrain = Callable[[str, int, Budget], tuple[Any, TrainResult, list[Progress]]]


@dataclass
class Run:
    """A finished tiny training run and everything it was given."""

    name: str
    env: EnvSpec
    config: Any
    result: TrainResult
    reports: list[Progress]


@pytest.fixture(scope="module", params=NAMES)
def run(
    request: pytest.FixtureRequest,
    tiny_train: TinyTrain,
    tiny_env: Callable[[str], EnvSpec],
    tiny_steps: int,
) -> Run:
    """One tiny step-budget run per algorithm, shared by the tests of this module."""
    name = request.param
    return Run(name, tiny_env(name), *tiny_train(name, SEED, Budget(tiny_steps)))


def _state(module: torch.nn.Module) -> dict[str, Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _assert_same_modules(a: dict[str, torch.nn.Module], b: dict[str, torch.nn.Module]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        sa, sb = a[name].state_dict(), b[name].state_dict()
        assert sa.keys() == sb.keys(), name
        for key in sa:
            assert torch.equal(sa[key], sb[key]), f"{name}.{key} differs"


def _assert_same_optimizer_state(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Equal optimiser state dicts: every state tensor torch.equal, param groups equal."""
    assert a["param_groups"] == b["param_groups"]
    assert a["state"].keys() == b["state"].keys()
    assert a["state"], "the optimiser has taken no step: nothing was compared"
    for idx, entries in a["state"].items():
        assert entries.keys() == b["state"][idx].keys()
        for key, value in entries.items():
            other = b["state"][idx][key]
            if isinstance(value, Tensor):
                assert torch.equal(value, other), f"state[{idx}][{key}] differs"
            else:
                assert value == other


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------


def test_registry_lists_ppo_and_ddpg() -> None:
    """Both algorithms are registered under their own names."""
    assert {"ppo", "ddpg"} <= set(ALGORITHMS)
    for name, entry in ALGORITHMS.items():
        assert entry.name == name
        assert get_algorithm(name) is entry


@pytest.mark.parametrize("name", NAMES)
def test_build_modules_gives_an_acting_policy(
    name: str, tiny_overrides: Callable[[str], dict[str, Any]]
) -> None:
    """The modules built for a checkpoint yield a policy that maps observations to actions."""
    entry = ALGORITHMS[name]
    torch.manual_seed(0)
    modules = entry.build_modules(entry.make_config(tiny_overrides(name)), 3, 1)
    assert modules
    policy = entry.make_policy(modules)
    actions = policy.act(torch.zeros(4, 3), "mean", None)
    assert actions.shape == (4, 1)
    assert torch.isfinite(actions).all()


def test_get_algorithm_unknown() -> None:
    """An unknown name is a UsageError listing the known ones."""
    with pytest.raises(UsageError) as info:
        get_algorithm("nope")
    message = str(info.value)
    assert "'nope'" in message
    assert all(name in message for name in ALGORITHMS)


def test_train_unknown_algorithm() -> None:
    """The entry point refuses an unknown algorithm before touching an env."""
    with pytest.raises(UsageError, match="nope"):
        train("nope", EnvSpec("Pendulum-v1"), 0, Budget(10))


# ---------------------------------------------------------------------------------------------
# Overrides
# ---------------------------------------------------------------------------------------------


def _fields_of_type(name: str, kind: Any) -> list[str]:
    """The config fields whose annotation is ``kind`` or ``kind | None``."""
    cls = ALGORITHMS[name].config_cls
    hints = typing.get_type_hints(cls)
    return [
        f.name
        for f in dataclasses.fields(cls)
        if hints[f.name] == kind or hints[f.name] == (kind | None)
    ]


@pytest.mark.parametrize("name", NAMES)
def test_unknown_override_suggests_close_match(name: str) -> None:
    """A misspelt hyperparameter is a UsageError that names the intended one."""
    target = _fields_of_type(name, int)[0]
    with pytest.raises(UsageError) as info:
        ALGORITHMS[name].make_config({target[:-1]: 1})
    message = str(info.value)
    assert repr(target[:-1]) in message
    assert "did you mean" in message
    assert target in message


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    ("kind", "bad"), [(int, "64"), (int, 2.5), (int, True), (float, "fast"), (bool, 1)]
)
def test_wrong_override_type(name: str, kind: type, bad: Any) -> None:
    """A value of the wrong type is a UsageError naming the field."""
    target = _fields_of_type(name, kind)[0]
    with pytest.raises(UsageError, match=target):
        ALGORITHMS[name].make_config({target: bad})


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_number_is_refused_for_every_float_hyperparameter(
    name: str, bad: float
) -> None:
    """A NaN passes every range check (``nan <= 0`` is false) and would train a NaN policy to
    FINISHED; every float field, optional ones included, refuses it by name."""
    for target in _fields_of_type(name, float):
        with pytest.raises(UsageError, match=f"{target} must be a finite number"):
            ALGORITHMS[name].make_config({target: bad})


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", ["wide", [16, "x"], 64])
def test_wrong_widths_type(name: str, bad: Any) -> None:
    """A layer-widths field (``hidden``) must be a list of integers."""
    target = _fields_of_type(name, tuple[int, ...])[0]
    with pytest.raises(UsageError, match=target):
        ALGORITHMS[name].make_config({target: bad})


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("ppo", {"gamma": 1.5}),
        ("ppo", {"rollout_steps": 0}),
        ("ppo", {"clip_eps": -0.1}),
        ("ddpg", {"polyak": 1.0}),
        ("ddpg", {"batch_size": 0}),
        ("ddpg", {"activation": "sigmoid"}),
    ],
)
def test_invalid_override_value(name: str, overrides: dict[str, Any]) -> None:
    """Out-of-range values surface as UsageError (not a bare ValueError from the config)."""
    with pytest.raises(UsageError):
        ALGORITHMS[name].make_config(overrides)


@pytest.mark.parametrize("name", NAMES)
def test_overrides_are_coerced(name: str) -> None:
    """Lists become tuples and integers become floats where the field wants them."""
    widths = _fields_of_type(name, tuple[int, ...])[0]
    number = _fields_of_type(name, float)[0]
    config = ALGORITHMS[name].make_config({widths: [8, 4], number: 1})
    assert getattr(config, widths) == (8, 4)
    assert isinstance(getattr(config, number), float)
    assert getattr(config, number) == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, widths, (1,))


# ---------------------------------------------------------------------------------------------
# Training conformance
# ---------------------------------------------------------------------------------------------


def test_step_budget_is_spent_exactly(run: Run, tiny_steps: int) -> None:
    """env_steps equals the step budget; every 200-step episode is recorded with a finite return."""
    result = run.result
    assert result.env_steps == tiny_steps
    assert result.episodes >= 1
    assert result.episodes == len(result.episode_returns) == len(result.episode_lengths)
    assert all(math.isfinite(r) for r in result.episode_returns)
    assert result.episode_lengths == [200] * result.episodes
    # Pendulum rewards lie in [-16.3, 0] per step.
    assert all(-16.3 * 200 <= r <= 0 for r in result.episode_returns)


def test_networks_are_finite(run: Run) -> None:
    """No NaN or inf in any trained parameter."""
    for name, module in run.result.modules.items():
        for key, value in module.state_dict().items():
            assert torch.isfinite(value).all(), f"{name}.{key}"


def test_progress_reports(run: Run) -> None:
    """Reports arrive with increasing env_steps and together carry every finished episode."""
    reports = run.reports
    assert len(reports) >= 2
    steps = [p.env_steps for p in reports]
    assert all(a < b for a, b in itertools.pairwise(steps))
    assert steps[-1] == run.result.env_steps
    assert [p.episodes for p in reports] == sorted(p.episodes for p in reports)
    assert reports[-1].episodes == run.result.episodes
    returns = [r for p in reports for r in p.episode_returns]
    assert returns == run.result.episode_returns
    for p in reports:
        assert len(p.episode_returns) == len(p.episode_lengths) == len(p.episode_steps)
        assert all(s <= p.env_steps for s in p.episode_steps)
        assert p.agent is not None
        assert "sps" in p.metrics


def test_same_seed_is_bit_identical(run: Run, tiny_train: TinyTrain, tiny_steps: int) -> None:
    """A second run with the same seed reproduces returns, parameters and optimiser state."""
    _, again, _ = tiny_train(run.name, SEED, Budget(tiny_steps))
    assert again.episode_returns == run.result.episode_returns
    _assert_same_modules(again.modules, run.result.modules)
    for name, opt in run.result.optimizers.items():
        _assert_same_optimizer_state(opt.state_dict(), again.optimizers[name].state_dict())


def test_different_seed_differs(run: Run, tiny_train: TinyTrain, tiny_steps: int) -> None:
    """Another seed gives other episodes and other parameters."""
    _, other, _ = tiny_train(run.name, SEED + 1, Budget(tiny_steps))
    assert other.episode_returns != run.result.episode_returns
    differs = []
    for name, module in run.result.modules.items():
        a, b = _state(module), _state(other.modules[name])
        differs += [not torch.equal(a[k], b[k]) for k in a]
    assert any(differs)


@pytest.mark.parametrize("name", NAMES)
def test_episode_budget(name: str, tiny_train: TinyTrain) -> None:
    """Budget(3, 'episodes') stops at the first report that has seen at least 3 episodes."""
    _, result, reports = tiny_train(name, SEED, Budget(3, "episodes"))
    assert result.episodes >= 3
    assert len(result.episode_returns) == result.episodes
    assert reports[-1].episodes == result.episodes
    assert all(p.episodes < 3 for p in reports[:-1])


ON_POLICY = [n for n in NAMES if "rollout_steps" in _fields_of_type(n, int)]


@pytest.mark.parametrize("name", ON_POLICY)
def test_last_rollout_of_one_step(
    name: str, tiny_overrides: Callable[[str], dict[str, Any]]
) -> None:
    """A step budget one past a whole rollout (one env) ends with a one-step rollout.

    The budget is still met exactly, and nothing warns (the suite treats warnings as errors).
    """
    overrides = tiny_overrides(name)
    budget = Budget(overrides["rollout_steps"] + 1)
    _, result = train(name, EnvSpec("Pendulum-v1", num_envs=1), 0, budget, overrides)
    assert result.env_steps == budget.amount


@pytest.mark.parametrize("name", NAMES)
def test_step_budget_not_divisible_by_num_envs(
    name: str, tiny_overrides: Callable[[str], dict[str, Any]]
) -> None:
    """Vector envs step together: a budget of 201 on 2 envs ends within one vector step of it."""
    _, result = train(
        name, EnvSpec("Pendulum-v1", num_envs=2), 0, Budget(201), tiny_overrides(name)
    )
    assert 201 <= result.env_steps < 201 + 2


# ---------------------------------------------------------------------------------------------
# Checkpoint round trip
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint_path(run: Run, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared run saved once per algorithm."""
    path = tmp_path_factory.mktemp(f"ckpt-{run.name}") / "checkpoint.pt"
    return save_checkpoint(path, run.name, run.config, run.env, SEED, run.result)


def test_checkpoint_metadata(run: Run, checkpoint_path: Path) -> None:
    """Algorithm, config, env, seed and counters come back as saved."""
    ckpt = load_checkpoint(checkpoint_path)
    assert ckpt.algorithm == run.name
    assert ckpt.config == run.config
    assert ckpt.env == run.env
    assert ckpt.seed == SEED
    assert ckpt.env_steps == run.result.env_steps
    assert ckpt.episodes == run.result.episodes
    assert not list(checkpoint_path.parent.glob(".checkpoint.pt.*"))  # no temporary file left


def test_checkpoint_modules_equal(run: Run, checkpoint_path: Path) -> None:
    """Every network's parameters load back bit for bit."""
    _assert_same_modules(load_checkpoint(checkpoint_path).modules, run.result.modules)


def test_checkpoint_normalizer_equal(run: Run, checkpoint_path: Path) -> None:
    """The loaded observation normaliser equals the saved one."""
    saved = run.result.agent.normalizer
    loaded = load_checkpoint(checkpoint_path).agent.normalizer
    assert loaded.enabled == saved.enabled
    assert loaded.clip == saved.clip
    assert loaded.obs_dim == saved.obs_dim
    np.testing.assert_array_equal(loaded.stats.mean, saved.stats.mean)
    np.testing.assert_array_equal(loaded.stats.var, saved.stats.var)
    assert loaded.stats.count == saved.stats.count
    probe = np.random.default_rng(0).normal(size=(16, saved.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(loaded(probe), saved(probe))


def test_checkpoint_optimizer_states_equal(run: Run, checkpoint_path: Path) -> None:
    """Every optimiser's state dict is saved, with equal state tensors."""
    loaded = load_checkpoint(checkpoint_path).optimizer_states
    assert loaded.keys() == run.result.optimizers.keys()
    for name, opt in run.result.optimizers.items():
        _assert_same_optimizer_state(opt.state_dict(), loaded[name])


def test_checkpoint_extra_state_equal(run: Run, checkpoint_path: Path) -> None:
    """Algorithm-specific state (PPO's value-target statistics) comes back equal."""
    loaded = load_checkpoint(checkpoint_path).extra_state
    assert loaded.keys() == run.result.extra_state.keys()
    for key, saved in run.result.extra_state.items():
        assert loaded[key].keys() == saved.keys()
        for k, v in saved.items():
            np.testing.assert_array_equal(loaded[key][k], v)


@pytest.mark.parametrize("mode", ["mean", "sampled"])
def test_checkpoint_agent_evaluates_identically(
    run: Run, checkpoint_path: Path, mode: ActionMode
) -> None:
    """The loaded agent earns exactly the returns of the original on the same seeds."""
    loaded = load_checkpoint(checkpoint_path).agent
    env = EnvSpec("Pendulum-v1", num_envs=2)
    original = evaluate(run.result.agent, env, episodes=2, mode=mode, seed=7)
    restored = evaluate(loaded, env, episodes=2, mode=mode, seed=7)
    np.testing.assert_array_equal(restored.returns, original.returns)
    np.testing.assert_array_equal(restored.lengths, original.lengths)


# ---------------------------------------------------------------------------------------------
# The on-policy env loop: truncation bootstrap and termination
# ---------------------------------------------------------------------------------------------


def _recognisable_value(obs: Tensor) -> Tensor:
    """A value that identifies its observation: ``1000 + sum_j 10^j obs_j`` (float64)."""
    weights = 10.0 ** torch.arange(obs.shape[-1], dtype=torch.float64)
    return 1000.0 + obs.double() @ weights


def _zero_policy(act_dim: int) -> Any:
    def policy(obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        n = obs.shape[0]
        return torch.zeros(n, act_dim), torch.zeros(n), _recognisable_value(obs)

    return policy


def _loop(env_id: str, num_envs: int, seed: int) -> EnvLoop:
    envs = make_vector_env(EnvSpec(env_id, num_envs=num_envs))
    space = envs.single_action_space
    shape = envs.single_observation_space.shape
    assert shape is not None
    obs_dim = int(np.prod(shape))
    normalizer = ObservationNormalizer(obs_dim, enabled=False)  # raw obs reach the value fn
    scaler = ActionScaler(space.low, space.high)  # type: ignore[attr-defined]
    return EnvLoop(envs, normalizer, scaler, seed, torch.device("cpu"))


def _value(obs: np.ndarray) -> np.ndarray:
    return _recognisable_value(torch.from_numpy(np.asarray(obs, dtype=np.float32))).numpy()


def test_env_loop_can_treat_truncation_as_termination() -> None:
    """``truncation="terminate"`` (the GPPO authors' rule): the truncated row's next value is 0,
    the rows around it are as with the bootstrap, and termination is not claimed."""
    seed, n, cut, steps = 5, 2, 199, 205
    rollouts = {}
    for truncation in ("bootstrap", "terminate"):
        loop = _loop("Pendulum-v1", n, seed)
        try:
            rollout = Rollout(steps, n, 3, 1)
            loop.collect(rollout, steps, _zero_policy(1), _recognisable_value, truncation)
        finally:
            loop.envs.close()
        rollouts[truncation] = rollout
    boot, term = rollouts["bootstrap"], rollouts["terminate"]
    np.testing.assert_array_equal(term.next_values[cut], np.zeros(n))
    assert (boot.next_values[cut] != 0).all()
    others = np.arange(steps) != cut
    np.testing.assert_array_equal(term.next_values[others], boot.next_values[others])
    np.testing.assert_array_equal(term.done, boot.done)
    assert not term.terminated.any()


def test_gppo_truncation_is_an_option_checked_by_name() -> None:
    entry = get_algorithm("gppo")
    assert entry.make_config({"truncation": "terminate"}).truncation == "terminate"
    with pytest.raises(UsageError, match="truncation"):
        entry.make_config({"truncation": "cut"})


@pytest.mark.parametrize("chunks", [(205,), (200, 5), (150, 55)])
def test_env_loop_bootstraps_truncation_from_final_observation(chunks: tuple[int, ...]) -> None:
    """Pendulum-v1 truncates at step 200: that row's next value is V(last state), not V(reset).

    The steps are collected in one or more consecutive rollouts, so the truncation falls in the
    middle of a rollout, on its last row (where the end-of-rollout bootstrap must not overwrite
    it), or in a later rollout (the loop's state carries over).
    """
    seed, n, cut = 5, 2, 199
    loop = _loop("Pendulum-v1", n, seed)
    parts = []
    try:
        for steps in chunks:
            rollout = Rollout(steps, n, 3, 1)
            assert loop.collect(rollout, steps, _zero_policy(1), _recognisable_value) == steps * n
            parts.append(rollout)
    finally:
        loop.envs.close()
    total = sum(chunks)
    assert loop.env_steps == total * n

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(part, name) for part in parts])

    done, values, next_values = cat("done"), cat("values"), cat("next_values")

    # The reference: the same env, seed and (zero) actions, stepped by hand.
    last_states, first_states = [], []
    for i in range(n):
        ref = make_env("Pendulum-v1")
        ref.reset(seed=seed + i)
        for _ in range(cut + 1):
            obs, _, _, truncated, _ = ref.step(np.zeros(1, dtype=np.float32))
        assert truncated
        last_states.append(obs)
        first_states.append(ref.reset()[0])
        ref.close()

    expected_done = np.zeros((total, n), dtype=bool)
    expected_done[cut] = True
    np.testing.assert_array_equal(done, expected_done)
    assert not cat("terminated").any()
    np.testing.assert_allclose(next_values[cut], _value(np.stack(last_states)), rtol=1e-6)
    np.testing.assert_array_equal(cat("obs")[cut + 1], np.stack(first_states))
    assert not np.allclose(next_values[cut], values[cut + 1])
    # Within an episode, the next value is the next row's value, across rollouts too ...
    np.testing.assert_allclose(next_values[:cut], values[1 : cut + 1], rtol=1e-6)
    np.testing.assert_allclose(next_values[cut + 1 : -1], values[cut + 2 :], rtol=1e-6)
    # ... and after the last row it is the value of the current state (the GAE bootstrap).
    np.testing.assert_allclose(next_values[-1], _value(loop.obs), rtol=1e-6)
    assert loop.tracker.count == n
    assert loop.tracker.drain()[1] == (cut + 1,) * n


def test_env_loop_does_not_bootstrap_termination() -> None:
    """Hopper-v5 with zero torques falls over and terminates: that row's next value is 0."""
    steps = 200
    loop = _loop("Hopper-v5", 1, 0)
    rollout = Rollout(steps, 1, 11, 3)
    try:
        loop.collect(rollout, steps, _zero_policy(3), _recognisable_value)
    finally:
        loop.envs.close()
    ended = np.flatnonzero(rollout.terminated[:, 0])
    assert len(ended) >= 1, "Hopper did not fall within the rollout; the test needs a termination"
    t = int(ended[0])
    assert rollout.done[t, 0]
    assert rollout.next_values[t, 0] == 0.0
    assert t + 1 < steps
    assert rollout.values[t + 1, 0] != 0.0  # the reset state has a (non-zero) value of its own
    np.testing.assert_allclose(rollout.next_values[:t, 0], rollout.values[1 : t + 1, 0], rtol=1e-6)
