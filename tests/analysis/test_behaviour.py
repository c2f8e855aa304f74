"""A training episode's forward distance, read off its return and length, against MuJoCo's own
``x_position``; and the report's table of it over the training budget, by hand."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

from gppo.analysis.behaviour import REWARD_TRAVEL, distance_over_training, training_distance
from gppo.analysis.frames import (
    CELL_COLUMNS,
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    FINAL_COLUMNS,
    TRAINING_COLUMNS,
    StudyFrames,
)
from gppo.analysis.tables import training_distance_table


@pytest.mark.parametrize("env_id", ["Walker2d-v5", "Hopper-v5"])
@pytest.mark.parametrize("time_limit", [1000, 25])  # episodes that terminate; cut by the limit
def test_the_distance_from_the_return_is_x_position_less_the_control_cost(
    env_id: str, time_limit: int
) -> None:
    travel = dataclasses.replace(REWARD_TRAVEL[env_id], time_limit=time_limit)
    env = gym.make(env_id, max_episode_steps=time_limit)
    rng = np.random.default_rng(0)
    returns, lengths, true, ctrl, ended = [], [], [], [], []
    for episode in range(6):
        _, info = env.reset(seed=episode)
        start, total, steps, cost = info["x_position"], 0.0, 0, 0.0
        while True:
            action = rng.uniform(-1.0, 1.0, env.action_space.shape)
            _, reward, terminated, truncated, info = env.step(action)
            total, steps = total + float(reward), steps + 1
            cost += travel.ctrl_weight * float(np.square(action).sum())
            if terminated or truncated:
                break
        returns.append(total)
        lengths.append(steps)
        true.append(info["x_position"] - start)
        ctrl.append(cost)
        ended.append(terminated)
    env.close()
    if time_limit == 25:
        assert 25 in lengths  # some episodes were cut, not ended
    derived = training_distance(np.array(returns), np.array(lengths), travel)
    # An episode that terminated on the time limit's last step reads as cut: one healthy step
    # too many counted, dt * healthy = 0.008 m too short (the returns do not say which it was).
    ambiguous = np.array(ended) & (np.array(lengths) == time_limit)
    shift = np.where(ambiguous, travel.dt * travel.healthy, 0.0)
    # Exact once the control cost is added back; short of the truth by that cost without it.
    np.testing.assert_allclose(derived + travel.dt * np.array(ctrl) + shift, true, atol=1e-9)
    assert np.all(derived <= np.array(true) + 1e-12)
    assert np.all(np.array(true) - derived < 0.05 * np.array(lengths) / 1000 + shift + 1e-9)


def _frames(training: list[dict[str, object]], still_seed: int) -> StudyFrames:
    keys = {"algorithm": "a", "env": "Walker2d-v5", "train_perturbation": "nominal"}
    cells, final = [], []
    for seed in (0, 1):
        cells.append(
            {
                "name": f"a/Walker2d-v5/nominal/seed={seed}",
                **keys,
                "seed": seed,
                "config_hash": f"h{seed}",
                "status": "FINISHED",
                "run_id": f"r{seed}",
                "budget_unit": "steps",
                "budget_amount": 300,
                "eval_episodes": 1,
                "env_steps": 300.0,
                "train_episodes": 3.0,
            }
        )
        final.append(
            {
                **keys,
                "seed": seed,
                "run_id": f"r{seed}",
                "eval_perturbation": "nominal",
                "gravity_scale": 1.0,
                "return_mean": 1000.0,
                "return_std": 0.0,
                "length_mean": 1000.0,
                "distance_mean": 0.2 if seed == still_seed else 9.0,
            }
        )
    rows = [{**keys, **row} for row in training]
    return StudyFrames(
        study="hand",
        cells=pd.DataFrame(cells, columns=list(CELL_COLUMNS)),
        final=pd.DataFrame(final, columns=list(FINAL_COLUMNS)),
        episodes=pd.DataFrame([], columns=list(EPISODE_COLUMNS)),
        curves=pd.DataFrame([], columns=list(CURVE_COLUMNS)),
        algorithms=("a",),
        envs=("Walker2d-v5",),
        train_perturbations=("nominal",),
        eval_perturbations=("nominal",),
        training=pd.DataFrame(rows, columns=list(TRAINING_COLUMNS)),
    )


def test_distance_over_training_bins_each_runs_episodes_then_averages_the_runs() -> None:
    """A 300-step budget in 3 bins of 100. Distance = 0.008 * (return - healthy steps)."""

    def episode(seed: int, n: int, step: int, metres: float, length: int) -> dict[str, object]:
        healthy = length if length >= 1000 else length - 1
        ret = metres / 0.008 + healthy
        return {"seed": seed, "episode": n, "env_steps": step, "return": ret, "length": length}

    training = [
        episode(0, 1, 40, 1.0, 10),
        episode(0, 2, 100, 3.0, 20),  # on the edge: the first bin, (0, 100]
        episode(1, 1, 90, 2.0, 30),
        episode(0, 3, 250, 0.5, 1000),  # the third bin; seed 1 has none there
        episode(1, 2, 260, 0.1, 1000),
        episode(1, 3, 280, 0.3, 1000),
    ]
    table = distance_over_training(_frames(training, still_seed=1), bins=3)
    assert list(table["bin_start"]) == [0, 200]  # nothing ended in (100, 200]
    first, third = table.iloc[0], table.iloc[1]
    assert first["distance"] == pytest.approx(((1.0 + 3.0) / 2 + 2.0) / 2)
    assert first["length"] == pytest.approx(((10 + 20) / 2 + 30) / 2)
    assert third["distance"] == pytest.approx((0.5 + (0.1 + 0.3) / 2) / 2)
    assert (first["runs"], third["runs"]) == (2, 2)
    shown = training_distance_table(
        table,
        pd.DataFrame({"algorithm": ["a"], "label": ["Walker2d-v5"]}),
        _frames(training, still_seed=1).final,
        "nominal",
    ).display.iloc[0]
    assert shown["0-100"] == "2.00 (22)"
    assert shown["200-300"] == "0.35 (1000)"
    assert shown["still at the end (nominal)"] == "1 of 2"


def test_no_table_for_a_task_whose_reward_does_not_tell_the_distance() -> None:
    frames = _frames([], still_seed=0)
    frames = dataclasses.replace(
        frames, training=frames.training.iloc[:0], envs=("InvertedPendulum-v5",)
    )
    assert distance_over_training(frames).empty
