"""``vectorization: async`` (each env copy in its own process) trains and evaluates exactly as
the default ``sync`` does: same seed, same episodes, same weights, same evaluation."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.evaluation import evaluate


@pytest.mark.parametrize("algorithm", ["ppo", "gppo"])
def test_async_envs_train_and_evaluate_like_sync(
    algorithm: str, tiny_overrides: Callable[[str], dict[str, Any]]
) -> None:
    """Hopper-v5 on 2 envs: its episodes end by termination at varying lengths, so the envs
    reset at different steps, which is where the two vector envs could drift apart."""
    sync = EnvSpec("Hopper-v5", num_envs=2)
    async_ = replace(sync, vectorization="async")
    results = {}
    for spec in (sync, async_):
        _, result = train(algorithm, spec, 5, Budget(400, "steps"), tiny_overrides(algorithm))
        evaluation = evaluate(result.agent, spec, episodes=3, mode="sampled", seed=2)
        results[spec.vectorization] = (result, evaluation)
    (a, eval_a), (b, eval_b) = results["sync"], results["async"]
    assert a.env_steps == b.env_steps == 400
    assert a.episodes == b.episodes
    assert a.episodes >= 4, "no episode ended: the comparison would be vacuous"
    assert b.episode_lengths == a.episode_lengths
    assert len(set(a.episode_lengths)) > 1
    np.testing.assert_array_equal(b.episode_returns, a.episode_returns)
    for name, module in a.modules.items():
        for (key, x), (_, y) in zip(
            module.state_dict().items(), b.modules[name].state_dict().items(), strict=True
        ):
            assert torch.equal(x, y), f"{name}.{key} differs"
    assert eval_b.lengths.tolist() == eval_a.lengths.tolist()
    np.testing.assert_array_equal(eval_b.returns, eval_a.returns)
    assert eval_b.env.vectorization == "async"
