"""GPPO against PPO protocol by protocol, beside the paper: pairs, the paper's statistic of
training, every action mode at nominal and Moon gravity, and the verdicts, on hand-built
frames whose answers are known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gppo.analysis import stats
from gppo.analysis.frames import (
    CELL_COLUMNS,
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    FINAL_COLUMNS,
    MODE_COLUMNS,
    TRAINING_COLUMNS,
    StudyFrames,
)
from gppo.analysis.paper import PAPER
from gppo.analysis.protocols import Pair, protocol_data, protocol_findings, protocol_pairs
from gppo.analysis.settings import Settings

SETTINGS = Settings(reps=200)
ROWS = {
    "gppo": ("gppo", "ours"),
    "ppo": ("ppo", "ours"),
    "gppo-authors": ("gppo", "authors"),
    "ppo-authors": ("ppo", "authors"),
}
#: Final returns per row and mode on Walker2d-v5 (nominal; the Moon's is half): under the
#: authors' protocol GPPO is far ahead, under ours far behind; in the mean-action mode the
#: authors' pair overlaps.
FINAL = {
    ("gppo", "authors"): [100.0, 110.0, 120.0],
    ("ppo", "authors"): [1000.0, 1010.0, 1020.0],
    ("gppo-authors", "authors"): [3000.0, 3010.0, 3020.0],
    ("ppo-authors", "authors"): [500.0, 510.0, 520.0],
    ("gppo", "mean"): [100.0, 110.0, 120.0],
    ("ppo", "mean"): [1000.0, 1010.0, 1020.0],
    ("gppo-authors", "mean"): [500.0, 1000.0, 1500.0],
    ("ppo-authors", "mean"): [600.0, 1100.0, 1400.0],
}
#: Training episodes per row and seed: returns 10 x episode + seed; the authors' GPPO runs
#: finish fewer episodes (seed 1 only 30), so its pair compares at episode 30.
EPISODES = {"gppo": 50, "ppo": 60, "gppo-authors": 40, "ppo-authors": 45}


def _frames() -> StudyFrames:
    cells, final, modes, training = [], [], [], []
    for row in ROWS:
        for seed in range(3):
            keys = {"algorithm": row, "env": "Walker2d-v5", "train_perturbation": "nominal"}
            keys["seed"] = seed
            cells.append({**keys, "name": f"{row}/{seed}", "status": "FINISHED"})
            for mode in ("authors", "mean"):
                for pert, scale in (("nominal", 1.0), ("gravity=moon", 0.5)):
                    record = {
                        **keys,
                        "run_id": f"{row}{seed}",
                        "eval_perturbation": pert,
                        "gravity_scale": np.nan,
                        "return_mean": FINAL[(row, mode)][seed] * scale,
                        "return_std": 1.0,
                        "length_mean": 100.0 * (seed + 1),
                        "distance_mean": float(seed),
                    }
                    modes.append({**record, "mode": mode})
                    if mode == "authors":
                        final.append(record)
            count = 30 if (row, seed) == ("gppo-authors", 1) else EPISODES[row]
            for episode in range(1, count + 1):
                training.append(
                    {
                        **keys,
                        "episode": episode,
                        "env_steps": 10 * episode,
                        "return": 10.0 * episode + seed,
                        "length": episode,
                    }
                )
    return StudyFrames(
        study="protocols",
        cells=pd.DataFrame(cells, columns=list(CELL_COLUMNS)),
        final=pd.DataFrame(final, columns=list(FINAL_COLUMNS)),
        episodes=pd.DataFrame(columns=list(EPISODE_COLUMNS)),
        curves=pd.DataFrame(columns=list(CURVE_COLUMNS)),
        algorithms=tuple(ROWS),
        envs=("Walker2d-v5",),
        train_perturbations=("nominal",),
        eval_perturbations=("nominal", "gravity=moon"),
        training=pd.DataFrame(training, columns=list(TRAINING_COLUMNS)),
        modes=pd.DataFrame(modes, columns=list(MODE_COLUMNS)),
        action_modes=("authors", "mean"),
        entries=ROWS,
    )


def test_a_pair_is_one_gppo_and_one_ppo_row_under_one_protocol() -> None:
    assert protocol_pairs(ROWS) == [
        Pair("ours", "gppo", "ppo"),
        Pair("authors", "gppo-authors", "ppo-authors"),
    ]
    two_gppo = {**ROWS, "gppo-wide": ("gppo", "ours"), "ddpg": ("ddpg", "ours")}
    assert protocol_pairs(two_gppo) == [Pair("authors", "gppo-authors", "ppo-authors")]


def test_each_row_holds_the_papers_statistic_and_every_mode_at_both_gravities() -> None:
    data = protocol_data(_frames(), PAPER, SETTINGS).set_index(["env", "protocol", "algorithm"])
    authors = data.loc[("Walker2d-v5", "authors", "gppo")]
    assert authors["episode"] == 30  # the last episode every run of the pair reached
    assert authors["train_iqm"] == pytest.approx(301.0)  # 300 + seeds 0, 1, 2: mean 1
    assert authors["train_length"] == pytest.approx(30.0)
    ours = data.loc[("Walker2d-v5", "ours", "ppo")]
    assert ours["episode"] == 50
    expected = float(stats.iqm(np.array([500.0, 505.0, 510.0])))
    assert ours["authors@gravity=moon_iqm"] == pytest.approx(expected)
    assert ours["mean@nominal_iqm"] == pytest.approx(1010.0)
    assert ours["mean@nominal_length"] == pytest.approx(200.0)
    assert ours["mean@nominal_distance"] == pytest.approx(1.0)
    assert ours["mean@nominal_low"] <= 1010.0 <= ours["mean@nominal_high"]
    published = data.loc[("Walker2d-v5", "published", "gppo")]
    assert published["train_iqm"] == 2525.06
    assert published["episode"] == 10_000


def test_the_findings_say_where_the_published_order_holds_is_reversed_or_not_resolved() -> None:
    frames = _frames()
    said = protocol_findings(protocol_data(frames, PAPER, SETTINGS), frames)
    walker = [s for s in said if s.startswith("Walker2d-v5")]
    assert len(walker) == 2
    ours, authors = walker
    assert "ours protocol (the paper has GPPO ahead of PPO)" in ours
    assert "final evaluation, authors' sampler, nominal: GPPO behind" in ours
    assert ours.count("the published order is reversed") == 4  # both modes, both gravities
    assert "authors' sampler, nominal: GPPO ahead" in authors
    assert "mean action, nominal: GPPO overlapping" in authors
    assert "mean action, nominal: GPPO overlapping (1000 [" in authors  # 1000 vs 1033
    assert "vs 1033 [" in authors
    assert authors.count("the published order holds") == 2  # the authors' sampler's two
    assert authors.count("the published order is not resolved") == 3  # the mean's, training
    # Humanoid-v5 has no runs: nothing said of it.
    assert not [s for s in said if s.startswith("Humanoid-v5")]
