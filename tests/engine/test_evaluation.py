"""N-episode evaluation: exact episode counts, agreement with a hand-stepped env, seeding."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from gppo.agent import ActionScaler, Agent
from gppo.algorithms import ALGORITHMS
from gppo.choices import ActionMode
from gppo.envs import EnvSpec, ObservationNormalizer, make_env, parse_perturbation
from gppo.errors import UsageError
from gppo.evaluation import evaluate


def _agent(env_id: str, seed: int = 0) -> Agent:
    """An untrained PPO agent (stochastic Gaussian policy, std 1) for ``env_id``."""
    env = make_env(env_id)
    try:
        obs_dim = int(np.prod(env.observation_space.shape))  # type: ignore[arg-type]
        low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    finally:
        env.close()
    entry = ALGORITHMS["ppo"]
    torch.manual_seed(seed)
    config = entry.make_config({"hidden": [16, 16]})
    policy = entry.make_policy(entry.build_modules(config, obs_dim, len(low)))
    normalizer = ObservationNormalizer(obs_dim)
    normalizer.update(np.random.default_rng(seed).normal(size=(32, obs_dim)))
    return Agent(policy, normalizer, ActionScaler(low, high), torch.device("cpu"))


@pytest.fixture(scope="module")
def hopper_agent() -> Agent:
    """Hopper-v5 episodes end by termination at varying lengths: a stricter test than Pendulum."""
    return _agent("Hopper-v5")


@pytest.fixture(scope="module")
def pendulum_agent() -> Agent:
    """Pendulum-v1 episodes always last 200 steps."""
    return _agent("Pendulum-v1")


def _by_hand(agent: Agent, env_id: str, episodes: int, mode: ActionMode, seed: int) -> Any:
    """The reference: one env stepped by hand, reset with ``seed`` once, then unseeded."""
    env = make_env(env_id)
    generator = torch.Generator().manual_seed(seed)
    returns, lengths = [], []
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(episodes):
            total, length, done = 0.0, 0, False
            while not done:
                action = agent.act(obs[None], mode, generator)[0]
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                length += 1
                done = terminated or truncated
            returns.append(total)
            lengths.append(length)
            obs, _ = env.reset()
    finally:
        env.close()
    return returns, lengths


@pytest.mark.parametrize("mode", ["mean", "sampled"])
def test_matches_hand_stepped_env(hopper_agent: Agent, mode: ActionMode) -> None:
    """One env: the returns and lengths are exactly those of stepping the env by hand."""
    result = evaluate(hopper_agent, EnvSpec("Hopper-v5"), 3, mode=mode, seed=4)
    returns, lengths = _by_hand(hopper_agent, "Hopper-v5", 3, mode, 4)
    assert result.lengths.tolist() == lengths
    np.testing.assert_allclose(result.returns, returns, rtol=1e-12)
    assert result.mode == mode
    assert result.deterministic is (mode == "mean")


def test_exact_number_of_episodes_over_parallel_envs(hopper_agent: Agent) -> None:
    """5 episodes over 3 envs: exactly 5 results, with plausible lengths."""
    result = evaluate(hopper_agent, EnvSpec("Hopper-v5", num_envs=3), 5, mode="sampled")
    assert result.returns.shape == result.lengths.shape == (5,)
    assert result.returns.dtype == np.float64
    assert result.lengths.dtype == np.int64
    assert ((result.lengths >= 1) & (result.lengths <= 1000)).all()
    assert len(set(result.lengths.tolist())) > 1  # terminations: lengths differ
    assert result.mean == pytest.approx(result.returns.mean())


def test_pendulum_lengths_are_the_time_limit(pendulum_agent: Agent) -> None:
    """Pendulum-v1 only truncates, at 200 steps: every length is 200."""
    result = evaluate(pendulum_agent, EnvSpec("Pendulum-v1", num_envs=3), 5, mode="mean")
    assert result.lengths.tolist() == [200] * 5
    assert np.isfinite(result.returns).all()


def test_fewer_episodes_than_envs(pendulum_agent: Agent) -> None:
    """Two episodes asked of four envs: two results."""
    result = evaluate(pendulum_agent, EnvSpec("Pendulum-v1", num_envs=4), 2)
    assert result.returns.shape == (2,)


@pytest.mark.parametrize("mode", ["mean", "sampled"])
def test_same_seed_reproduces(hopper_agent: Agent, mode: ActionMode) -> None:
    """The same seed gives identical returns; with sampling, another seed gives others."""
    spec = EnvSpec("Hopper-v5", num_envs=2)
    a = evaluate(hopper_agent, spec, 3, mode=mode, seed=1)
    b = evaluate(hopper_agent, spec, 3, mode=mode, seed=1)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    c = evaluate(hopper_agent, spec, 3, mode=mode, seed=2)
    assert not np.array_equal(a.returns, c.returns)


def test_evaluation_does_not_update_normalizer(pendulum_agent: Agent) -> None:
    """The agent's observation statistics are frozen during evaluation."""
    before = pendulum_agent.normalizer.stats.state_dict()
    evaluate(pendulum_agent, EnvSpec("Pendulum-v1", num_envs=2), 2)
    after = pendulum_agent.normalizer.stats.state_dict()
    np.testing.assert_array_equal(after["mean"], before["mean"])
    assert after["count"] == before["count"]


def test_perturbation_is_evaluated(pendulum_agent: Agent) -> None:
    """Evaluating on a perturbed variant runs those dynamics and records the env."""
    spec = EnvSpec("Pendulum-v1", num_envs=2)
    moon = spec.with_perturbation(parse_perturbation("gravity=moon"))
    nominal = evaluate(pendulum_agent, spec, 2, seed=0)
    perturbed = evaluate(pendulum_agent, moon, 2, seed=0)
    assert perturbed.env == moon
    assert not np.array_equal(nominal.returns, perturbed.returns)


@pytest.mark.parametrize("episodes", [0, -3])
def test_no_episodes_is_usage_error(pendulum_agent: Agent, episodes: int) -> None:
    """At least one episode is needed."""
    with pytest.raises(UsageError, match="episode"):
        evaluate(pendulum_agent, EnvSpec("Pendulum-v1"), episodes)


def _walker_distances_by_hand(agent: Agent, episodes: int, seed: int) -> list[float]:
    """Walker2d-v5 stepped by hand: the torso's x coordinate (qpos[0], which the task reports
    as ``x_position``) at each episode's end minus at its start."""
    env = make_env("Walker2d-v5")
    generator = torch.Generator().manual_seed(seed)
    out = []
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(episodes):
            start = float(env.unwrapped.data.qpos[0])  # type: ignore[attr-defined]
            done = False
            while not done:
                action = agent.act(obs[None], "mean", generator)[0]
                obs, _, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
            out.append(float(env.unwrapped.data.qpos[0]) - start)  # type: ignore[attr-defined]
            obs, _ = env.reset()
    finally:
        env.close()
    return out


def test_forward_distance_is_the_x_position_change_of_each_episode() -> None:
    agent = _agent("Walker2d-v5", seed=1)
    result = evaluate(agent, EnvSpec("Walker2d-v5"), 3, seed=2)
    by_hand = _walker_distances_by_hand(agent, 3, 2)
    assert result.distances.shape == (3,)
    np.testing.assert_allclose(result.distances, by_hand, rtol=0, atol=1e-12)
    assert np.all(result.distances != 0)  # the episodes did move (the test is not vacuous)


def test_forward_distance_over_parallel_envs_keeps_episode_order(hopper_agent: Agent) -> None:
    """Sub-env order, as returns: with several envs each episode keeps its own start (the first
    sub-env's first episode matches a one-env evaluation up to the float noise of acting on a
    batch of 3 instead of 1)."""
    result = evaluate(hopper_agent, EnvSpec("Hopper-v5", num_envs=3), 7, seed=5)
    assert result.distances.shape == (7,)
    assert np.isfinite(result.distances).all()
    single = [evaluate(hopper_agent, EnvSpec("Hopper-v5"), 1, seed=5).distances[0]]
    assert result.distances[0] == pytest.approx(single[0], abs=1e-6)


def test_tasks_without_x_position_have_nan_distances(pendulum_agent: Agent) -> None:
    result = evaluate(pendulum_agent, EnvSpec("Pendulum-v1", num_envs=2), 3, seed=0)
    assert np.isnan(result.distances).all()
    assert result.distances.shape == (3,)


def _parallel_by_hand(
    agent: Agent, env_id: str, num_envs: int, seed: int, steps_until: Any
) -> list[list[tuple[int, float, int]]]:
    """``num_envs`` separate envs stepped by hand in lockstep, as a vector env steps them
    (sub-env ``i`` reset with ``seed + i``, then reset unseeded as each episode ends).

    Returns, per sub-env, its episodes as ``(finish step, return, length)``; stepping stops
    when ``steps_until(episodes)`` is true.
    """
    envs = [make_env(env_id) for _ in range(num_envs)]
    generator = torch.Generator().manual_seed(seed)
    episodes: list[list[tuple[int, float, int]]] = [[] for _ in envs]
    try:
        obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
        totals, lengths, step = np.zeros(num_envs), np.zeros(num_envs, dtype=int), 0
        while not steps_until(episodes):
            actions = agent.act(obs, "sampled", generator)
            step += 1
            for i, env in enumerate(envs):
                next_obs, reward, terminated, truncated, _ = env.step(actions[i])
                totals[i] += float(reward)
                lengths[i] += 1
                if terminated or truncated:
                    episodes[i].append((step, float(totals[i]), int(lengths[i])))
                    totals[i], lengths[i] = 0.0, 0
                    next_obs, _ = env.reset()
                obs[i] = next_obs
    finally:
        for env in envs:
            env.close()
    return episodes


def test_parallel_envs_each_give_a_fixed_share_not_the_first_to_finish() -> None:
    """Three Hopper-v5 envs, 6 episodes, sampled actions: each env gives exactly 2, in sub-env
    order, equal to the envs stepped by hand, although the envs' episodes differ widely in
    length (the first 6 episodes to finish hold none of the first env's, 4 of the second's:
    a shorter-biased set, which a "first N to finish" evaluation would return)."""
    agent = _agent("Hopper-v5", seed=0)
    episodes, num_envs, seed = 6, 3, 2
    result = evaluate(
        agent, EnvSpec("Hopper-v5", num_envs=num_envs), episodes, mode="sampled", seed=seed
    )

    share = episodes // num_envs
    by_env = _parallel_by_hand(
        agent, "Hopper-v5", num_envs, seed, lambda eps: all(len(e) >= share for e in eps)
    )
    fixed = [ep for env_episodes in by_env for ep in env_episodes[:share]]
    assert result.lengths.tolist() == [length for _, _, length in fixed]
    np.testing.assert_allclose(result.returns, [ret for _, ret, _ in fixed], rtol=1e-12)

    # Not vacuous: the first 6 episodes to finish are not the fixed shares here.
    first_to_finish = sorted(
        (ep for env_episodes in by_env for ep in env_episodes), key=lambda ep: ep[0]
    )[:episodes]
    taken = [sum(ep in env_episodes for ep in first_to_finish) for env_episodes in by_env]
    assert taken != [share] * num_envs, by_env
    assert sorted(ep[2] for ep in first_to_finish) != sorted(ep[2] for ep in fixed), by_env
    assert result.lengths.mean() > np.mean([ep[2] for ep in first_to_finish]) + 5
