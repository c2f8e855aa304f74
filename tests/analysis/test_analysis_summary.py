"""The report's estimates on small hand-made frames, against hand computations."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pytest

from gppo.analysis import curves, summary, tables
from gppo.analysis.frames import (
    CELL_COLUMNS,
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    FINAL_COLUMNS,
    TRAIN_RETURN,
    StudyFrames,
)
from gppo.analysis.scores import (
    Task,
    aggregate_matrix,
    by_cell,
    final_scores,
    normalisation,
    train_tail_scores,
)
from gppo.analysis.settings import Settings

SETTINGS = Settings(reps=200, curve_reps=200, curve_points=4, tail_fraction=0.5)


def frames(
    returns: dict[tuple[str, str], Sequence[float]],
    evaluate: Sequence[str] = ("nominal",),
    planned: int | None = None,
) -> StudyFrames:
    """Frames with one FINISHED run per listed final return, ``(algorithm, env) -> returns``;
    each run's return under every other perturbation is half the nominal one."""
    cells, final, episodes, curves = [], [], [], []
    algorithms = tuple(dict.fromkeys(a for a, _ in returns))
    envs = tuple(dict.fromkeys(e for _, e in returns))
    for (algorithm, env), values in returns.items():
        for seed in range(planned or len(values)):
            done = seed < len(values)
            keys = {
                "algorithm": algorithm,
                "env": env,
                "train_perturbation": "nominal",
                "seed": seed,
            }
            cells.append(
                {
                    "name": f"{algorithm}/{env}/nominal/seed={seed}",
                    **keys,
                    "config_hash": f"h{algorithm}{env}{seed}",
                    "status": "FINISHED" if done else "FAILED",
                    "run_id": f"r{seed}" if done else "",
                    "budget_unit": "steps",
                    "budget_amount": 100,
                    "eval_episodes": 2,
                    "env_steps": 100.0,
                    "train_episodes": 4.0,
                }
            )
            if not done:
                continue
            value = values[seed]
            for pert in evaluate:
                mean = value if pert == "nominal" else value / 2
                final.append(
                    {
                        **keys,
                        "run_id": f"r{seed}",
                        "eval_perturbation": pert,
                        "gravity_scale": 1.0 if pert == "nominal" else 0.5,
                        "return_mean": mean,
                        "return_std": 1.0,
                        "length_mean": 10.0 + seed if pert == "nominal" else 5.0,
                        # Hopper-v5 moves: seed s walks s + 1 (half of it under a perturbation);
                        # other tasks report no x_position.
                        "distance_mean": (seed + 1.0) * (1.0 if pert == "nominal" else 0.5)
                        if env.startswith("Hopper")
                        else math.nan,
                    }
                )
                for episode, r in enumerate((mean - 1.0, mean + 1.0)):
                    episodes.append(
                        {
                            **keys,
                            "eval_perturbation": pert,
                            "episode": episode,
                            "return": r,
                            "length": 10,
                        }
                    )
            points = zip((10, 30, 60, 90), (0.0, 1.0, 2.0, value), strict=True)
            for episode, (step, r) in enumerate(points, 1):
                curves.append(
                    {
                        **keys,
                        "metric": TRAIN_RETURN,
                        "env_steps": step,
                        "episode": episode,
                        "value": r,
                    }
                )
    return StudyFrames(
        study="hand",
        cells=pd.DataFrame(cells, columns=list(CELL_COLUMNS)),
        final=pd.DataFrame(final, columns=list(FINAL_COLUMNS)),
        episodes=pd.DataFrame(episodes, columns=list(EPISODE_COLUMNS)),
        curves=pd.DataFrame(curves, columns=list(CURVE_COLUMNS)),
        algorithms=algorithms,
        envs=envs,
        train_perturbations=("nominal",),
        eval_perturbations=tuple(evaluate),
    )


def test_final_estimates_by_hand() -> None:
    data = frames({("a", "InvertedPendulum-v5"): [100.0, 200.0, 300.0, 400.0, 1200.0]})
    row = summary.final_estimates(data, SETTINGS).iloc[0]
    assert row["iqm"] == pytest.approx(300.0)  # the middle three
    assert row["mean"] == pytest.approx(440.0)
    assert row["median"] == pytest.approx(300.0)
    assert row["og"] == pytest.approx(1000 - (100 + 200 + 300 + 400 + 1000) / 5)
    assert row["tail_iqm"] == pytest.approx(np.mean([(2 + v) / 2 for v in (200, 300, 400)]))
    assert row["iqm_low"] <= row["iqm"] <= row["iqm_high"]


def test_end_of_training_scores_by_hand() -> None:
    """Training returns 0, 1, 2, v end at steps 10, 30, 60, 90 of a 100-step budget."""
    data = frames({("a", "Hopper-v5"): [10.0, 20.0]})
    late = train_tail_scores(data, 0.5)  # steps past 50: the episodes ending at 60 and 90
    np.testing.assert_allclose(late["score"], [(2 + 10) / 2, (2 + 20) / 2])
    none_late = train_tail_scores(data, 0.05)  # none ends past 95: the last episode
    np.testing.assert_allclose(none_late["score"], [10.0, 20.0])
    by_episode = StudyFrames(
        **{**data.__dict__, "cells": data.cells.assign(budget_unit="episodes", budget_amount=4)}
    )
    np.testing.assert_allclose(train_tail_scores(by_episode, 0.5)["score"], [6.0, 11.0])


def test_cells_without_runs_stay_in_the_table_empty() -> None:
    data = frames({("a", "Hopper-v5"): [1.0, 2.0], ("b", "Walker2d-v5"): [3.0]}, planned=3)
    table = summary.final_estimates(data, SETTINGS).set_index(["algorithm", "label"])
    assert table.loc[("a", "Walker2d-v5"), "runs"] == 0
    assert math.isnan(table.loc[("a", "Walker2d-v5"), "iqm"])
    assert table.loc[("a", "Hopper-v5"), "planned"] == 3
    assert math.isnan(table.loc[("a", "Hopper-v5"), "og"])  # no known best return


def test_normalisation_and_the_rectangular_matrix() -> None:
    data = frames(
        {
            ("a", "Hopper-v5"): [0.0, 10.0, 20.0],
            ("b", "Hopper-v5"): [40.0, 30.0],
            ("a", "InvertedPendulum-v5"): [500.0, 1000.0],
            ("b", "InvertedPendulum-v5"): [250.0],
        }
    )
    scores = final_scores(data)
    tasks = [Task("Hopper-v5", "nominal"), Task("InvertedPendulum-v5", "nominal")]
    norm = normalisation(scores, tasks)
    assert norm[tasks[0]] == (0.0, 40.0, False)  # the study's own worst and best run
    assert norm[tasks[1]] == (0.0, 1000.0, True)
    matrix = aggregate_matrix(by_cell(scores), ("a", "b"), tasks, norm)
    np.testing.assert_allclose(matrix.scores["a"], [[0.0, 0.5], [0.25, 1.0]])  # seeds 0, 1
    np.testing.assert_allclose(matrix.scores["b"], [[1.0, 0.25]])
    assert matrix.dropped == {"a": 1, "b": 1}
    assert matrix.known is False


def test_robustness_rows_say_how_long_and_how_far_the_agents_went() -> None:
    data = frames(
        {("a", "Hopper-v5"): [10.0, 20.0, 30.0], ("a", "Pendulum-v1"): [1.0, 2.0]},
        evaluate=("nominal", "gravity=0.5"),
    )
    robust = summary.robustness_estimates(data, SETTINGS).set_index(["label", "eval_perturbation"])
    hopper_nominal = robust.loc[("Hopper-v5", "nominal")]
    assert hopper_nominal["length"] == pytest.approx(np.mean([10.0, 11.0, 12.0]))
    assert hopper_nominal["distance"] == pytest.approx(np.mean([1.0, 2.0, 3.0]))
    assert robust.loc[("Hopper-v5", "gravity=0.5"), "distance"] == pytest.approx(1.0)
    assert robust.loc[("Hopper-v5", "gravity=0.5"), "length"] == pytest.approx(5.0)
    assert math.isnan(robust.loc[("Pendulum-v1", "nominal"), "distance"])
    table = tables.robustness_table(summary.robustness_estimates(data, SETTINGS), "nominal")
    shown = table.display.set_index(["task", "evaluated on"])
    assert shown.loc[("Hopper-v5", "nominal"), "forward distance"] == "2.00"
    assert shown.loc[("Hopper-v5", "nominal"), "episode length"] == "11"
    assert shown.loc[("Pendulum-v1", "nominal"), "forward distance"] == tables.EMPTY
    assert any("standing still" in note for note in table.notes)


def test_robustness_change_and_evaluation_pooling() -> None:
    data = frames({("a", "Hopper-v5"): [10.0, 20.0, 30.0]}, evaluate=("nominal", "gravity=0.5"))
    robust = summary.robustness_estimates(data, SETTINGS).set_index("eval_perturbation")
    assert robust.loc["gravity=0.5", "change"] == pytest.approx(10.0 - 20.0)
    assert robust.loc["gravity=0.5", "change_pct"] == pytest.approx(-50.0)
    assert robust.loc["nominal", "std"] == pytest.approx(np.std([10.0, 20.0, 30.0]))
    pooled = summary.evaluation_summary(data).iloc[0]
    values = [9.0, 11.0, 19.0, 21.0, 29.0, 31.0]
    assert pooled["mean"] == pytest.approx(np.mean(values))
    assert pooled["std"] == pytest.approx(np.std(values))
    assert pooled["source"] == "evaluation.csv"
    # Without the per-episode file the same numbers come from the runs' mean and std.
    fallback = summary.evaluation_summary(
        StudyFrames(**{**data.__dict__, "episodes": data.episodes.iloc[:0]})
    ).iloc[0]
    assert fallback["source"] == "final metrics"
    assert fallback["mean"] == pytest.approx(pooled["mean"])
    assert fallback["std"] == pytest.approx(pooled["std"])


def test_probability_of_improvement_by_hand() -> None:
    data = frames({("a", "Hopper-v5"): [5.0, 6.0, 7.0], ("b", "Hopper-v5"): [1.0, 2.0, 6.0]})
    rows = summary.improvement_estimates(data, SETTINGS)
    overall = rows[rows["task"] == "all tasks"].iloc[0]
    # a=5 beats 1 and 2; a=6 beats 1 and 2 and ties 6; a=7 beats all three.
    assert overall["point"] == pytest.approx((2 + 2.5 + 3) / 9)
    assert overall["low"] <= overall["point"] <= overall["high"]


def test_binned_curve_by_hand() -> None:
    edges = np.array([0.0, 25.0, 50.0, 75.0, 100.0])
    x = np.array([10.0, 20.0, 60.0, 100.0])
    v = np.array([1.0, 3.0, 5.0, 7.0])
    np.testing.assert_allclose(curves._binned(x, v, edges), [2.0, 2.0, 5.0, 7.0])
    np.testing.assert_allclose(curves._binned(x[2:], v[2:], edges), [np.nan, np.nan, 5.0, 7.0])


def test_curves_leave_out_points_before_every_run_has_one() -> None:
    data = frames({("a", "Hopper-v5"): [10.0, 20.0, 30.0]})
    points = curves.curve_estimates(data, SETTINGS)
    assert list(points["x"]) == [22.5, 45.0, 67.5, 90.0]  # 4 bins up to the shortest run's end
    assert points["point"].iloc[-1] == pytest.approx(20.0)
    assert (points["axis"] == "env steps").all()
