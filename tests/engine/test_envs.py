"""The env factory, the SAME_STEP autoreset contract, and observation normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from gppo.envs import (
    EnvSpec,
    ObservationNormalizer,
    RunningMeanStd,
    check_env_id,
    final_observations,
    make_env,
    make_vector_env,
)
from gppo.errors import UsageError

PENDULUM_LIMIT = 200  # Pendulum-v1's TimeLimit

# ---------------------------------------------------------------------------------------------
# Env ids and specs
# ---------------------------------------------------------------------------------------------


def test_check_env_id_accepts_registered() -> None:
    """A registered id passes silently."""
    check_env_id("Pendulum-v1")
    check_env_id("Walker2d-v5")


@pytest.mark.parametrize(
    ("typo", "suggestion"),
    [("Walker2d-v9", "Walker2d-v5"), ("Pendulm-v1", "Pendulum-v1"), ("hopper-v5", "Hopper-v5")],
)
def test_check_env_id_suggests_close_matches(typo: str, suggestion: str) -> None:
    """An unknown id is a UsageError that quotes it and names close registered ids."""
    with pytest.raises(UsageError) as info:
        check_env_id(typo)
    message = str(info.value)
    assert repr(typo) in message
    assert "did you mean" in message
    assert suggestion in message


def test_check_env_id_without_close_match() -> None:
    """With nothing close, the message has no empty suggestion list."""
    with pytest.raises(UsageError) as info:
        check_env_id("zzzzzzzzzzzzzzzzz")
    assert "did you mean" not in str(info.value)


def test_make_env_rejects_discrete_actions() -> None:
    """The algorithms need Box actions: CartPole is refused with a UsageError."""
    with pytest.raises(UsageError, match="Box"):
        make_env("CartPole-v1")


def test_env_spec_rejects_zero_envs() -> None:
    """num_envs must be at least one."""
    with pytest.raises(UsageError, match="num_envs"):
        EnvSpec("Pendulum-v1", num_envs=0)


# ---------------------------------------------------------------------------------------------
# SAME_STEP autoreset and final observations
# ---------------------------------------------------------------------------------------------


def test_same_step_autoreset_reports_true_final_observation() -> None:
    """At truncation, info['final_obs'] is the last state and obs the next episode's first.

    The reference is a single env with the same seed and actions: its step that truncates
    returns the last state, and its next reset (unseeded, same RNG stream) the first state of the
    next episode.
    """
    seed = 11
    envs = make_vector_env(EnvSpec("Pendulum-v1", num_envs=2))
    refs = [make_env("Pendulum-v1") for _ in range(2)]
    try:
        envs.reset(seed=seed)
        for i, ref in enumerate(refs):
            ref.reset(seed=seed + i)
        action = np.full((2, 1), 0.3, dtype=np.float32)
        for t in range(PENDULUM_LIMIT):
            obs, _, terminated, truncated, info = envs.step(action)
            ref_steps = [ref.step(action[i]) for i, ref in enumerate(refs)]
            if t < PENDULUM_LIMIT - 1:
                assert not truncated.any()
        assert truncated.all()
        assert not terminated.any()
        done = terminated | truncated
        final = final_observations(obs, done, info)
        for i, ref in enumerate(refs):
            ref_last, _, _, ref_truncated, _ = ref_steps[i]
            assert ref_truncated
            np.testing.assert_array_equal(final[i], ref_last)
            np.testing.assert_array_equal(info["final_obs"][i], ref_last)
            ref_first, _ = ref.reset()
            np.testing.assert_array_equal(obs[i], ref_first)  # SAME_STEP: reset obs returned
            assert not np.array_equal(final[i], obs[i])
    finally:
        envs.close()
        for ref in refs:
            ref.close()


def test_final_observations_only_replaces_done_rows() -> None:
    """With sub-envs out of step, only the env that ended gets its final obs substituted."""
    envs = make_vector_env(EnvSpec("Pendulum-v1", num_envs=2))
    try:
        envs.reset(seed=0)
        action = np.zeros((2, 1), dtype=np.float32)
        for _ in range(50):
            envs.step(action)
        # Restart env 1 alone, so env 0 truncates 50 steps before env 1 does.
        mask = {"reset_mask": np.array([False, True])}
        envs.reset(seed=[None, 5], options=mask)  # type: ignore[arg-type]  # lists are accepted
        for _ in range(PENDULUM_LIMIT - 50):
            obs, _, terminated, truncated, info = envs.step(action)
        done = terminated | truncated
        assert done.tolist() == [True, False]
        final = final_observations(obs, done, info)
        np.testing.assert_array_equal(final[0], info["final_obs"][0])
        assert not np.array_equal(final[0], obs[0])
        np.testing.assert_array_equal(final[1], obs[1])
    finally:
        envs.close()


def test_final_observations_without_done_returns_obs() -> None:
    """Nothing ended: the observations come back unchanged (no final_obs key needed)."""
    obs = np.arange(6, dtype=np.float32).reshape(2, 3)
    out = final_observations(obs, np.array([False, False]), {})
    np.testing.assert_array_equal(out, obs)


def test_final_observations_does_not_modify_input() -> None:
    """The done rows are replaced in a copy; the caller's next_obs keeps the reset states."""
    obs = np.zeros((2, 3), dtype=np.float32)
    info = {"final_obs": np.array([None, np.ones(3, dtype=np.float32)], dtype=object)}
    out = final_observations(obs, np.array([False, True]), info)
    np.testing.assert_array_equal(out, [[0, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(obs, np.zeros((2, 3)))


# ---------------------------------------------------------------------------------------------
# Running statistics and the observation normaliser
# ---------------------------------------------------------------------------------------------


def test_running_mean_std_batched_equals_concatenation() -> None:
    """Folding batches in one by one gives np.mean / np.var of their concatenation."""
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=3.0, scale=2.0, size=(n, 4)) for n in (1, 7, 50, 3)]
    stats = RunningMeanStd((4,))
    for batch in batches:
        stats.update(batch)
    everything = np.concatenate(batches)
    np.testing.assert_allclose(stats.mean, everything.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats.var, everything.var(axis=0), rtol=1e-10)
    assert stats.count == len(everything)


def test_running_mean_std_ignores_empty_batch() -> None:
    """An empty batch changes nothing."""
    stats = RunningMeanStd((2,))
    stats.update(np.array([[1.0, 2.0], [3.0, 6.0]]))
    stats.update(np.zeros((0, 2)))
    np.testing.assert_allclose(stats.mean, [2.0, 4.0])
    assert stats.count == 2


def test_running_mean_std_state_dict_round_trip() -> None:
    """Loading a state dict reproduces mean, var and count, and later updates agree."""
    rng = np.random.default_rng(1)
    a = RunningMeanStd((3,))
    a.update(rng.normal(size=(10, 3)))
    b = RunningMeanStd((3,))
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(b.mean, a.mean)
    np.testing.assert_array_equal(b.var, a.var)
    assert b.count == a.count
    more = rng.normal(size=(5, 3))
    a.update(more)
    b.update(more)
    np.testing.assert_array_equal(b.mean, a.mean)


def test_state_dict_is_a_copy() -> None:
    """A saved state dict does not change when the statistics move on."""
    stats = RunningMeanStd((2,))
    stats.update(np.ones((3, 2)))
    state = stats.state_dict()
    stats.update(np.full((3, 2), 5.0))
    np.testing.assert_array_equal(state["mean"], [1.0, 1.0])


def test_normalizer_standardises() -> None:
    """After an update, the batch itself is mapped to zero mean and unit variance."""
    rng = np.random.default_rng(2)
    obs = rng.normal(loc=[1.0, -5.0], scale=[0.5, 3.0], size=(1000, 2))
    norm = ObservationNormalizer(2, clip=100.0)
    norm.update(obs)
    out = norm(obs)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.std(axis=0), 1.0, rtol=1e-4)


def test_normalizer_clips() -> None:
    """Outliers are clipped to [-clip, clip]."""
    norm = ObservationNormalizer(1, clip=2.0)
    norm.update(np.array([[-1.0], [1.0]]))  # mean 0, var 1
    out = norm(np.array([[100.0], [-100.0], [0.5]]))
    np.testing.assert_allclose(out[:, 0], [2.0, -2.0, 0.5], rtol=1e-6)


def test_disabled_normalizer_is_identity() -> None:
    """enabled=False: updates are ignored and observations pass through (as float32)."""
    norm = ObservationNormalizer(2, enabled=False, clip=1.0)
    norm.update(np.array([[100.0, 200.0], [300.0, 400.0]]))
    obs = np.array([[50.0, -70.0]], dtype=np.float32)
    np.testing.assert_array_equal(norm(obs), obs)
    assert norm.stats.count == 0


def test_normalizer_state_dict_round_trip() -> None:
    """A fresh normaliser loaded from a state dict normalises identically."""
    rng = np.random.default_rng(3)
    a = ObservationNormalizer(3, clip=5.0)
    a.update(rng.normal(size=(20, 3)) * 4.0)
    b = ObservationNormalizer(3, enabled=False, clip=10.0)
    b.load_state_dict(a.state_dict())
    assert b.enabled
    assert b.clip == 5.0
    probe = rng.normal(size=(8, 3)).astype(np.float32) * 10
    np.testing.assert_array_equal(b(probe), a(probe))


def test_normalizer_does_not_update_when_called() -> None:
    """Normalising (acting) never changes the statistics; only update() does."""
    norm = ObservationNormalizer(2)
    norm.update(np.array([[0.0, 0.0], [2.0, 2.0]]))
    before = norm.stats.state_dict()
    norm(np.full((4, 2), 9.0))
    np.testing.assert_array_equal(norm.stats.mean, before["mean"])
