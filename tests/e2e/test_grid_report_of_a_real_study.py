"""The robustness grid of a real (tiny) study, from its cells' evaluations to its report.

``gppo-study run`` trains and evaluates the cells, which log ``grid/<point>/<stat>`` and a
per-episode ``grid_evaluation.csv`` for every point of a gravity x mass x friction grid;
``gppo-study report`` reads them back. What a cell logged is held against its episode tables
and against a fresh evaluation of its saved agent under each point's dynamics, and the report's
grid table against what the cells logged: a point evaluated under the wrong dynamics, a metric
logged or read under another point's name, a summary computed wrongly or a worst case taken
over the wrong thing fails here.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from study_helpers import role_of, store_uri, study_runs, tag_of

from gppo.checkpoint import load_checkpoint
from gppo.cli import main
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET
from gppo.tracking.tags import metric_key

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

POINTS = (
    "nominal",
    "friction=2",
    "mass=2",
    "mass=2,friction=2",
    "gravity=0.5",
    "gravity=0.5,friction=2",
    "gravity=0.5,mass=2",
    "gravity=0.5,mass=2,friction=2",
)
SEEDS = 2
EPISODES = 2  # per grid point, and of the final evaluation


@pytest.fixture(scope="module")
def real_grid_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """PPO on 128 Hopper-v5 steps, 2 seeds, each model evaluated on a 2 x 2 x 2 grid (2
    episodes per point), run by ``gppo-study run`` and reported by ``gppo-study report``."""
    root = tmp_path_factory.mktemp("real_grid_report")
    study = root / "study.yaml"
    study.write_text(f"""\
name: real-grid
output: {root / "out"}
seeds: {SEEDS}
algorithms:
  - {{name: ppo, overrides: {{rollout_steps: 64, minibatch_size: 64, epochs: 1, hidden: [8]}}}}
environments:
  - {{id: Hopper-v5, steps: 128, num_envs: 2}}
evaluation: {{episodes: {EPISODES}}}
evaluate_grid: {{gravity: [1, 0.5], mass: [1, 2], friction: [1, 2], episodes: {EPISODES}}}
executor: {{kind: local, workers: 1}}
system_metrics: false
""")
    assert main(["run", str(study)]) == 0
    assert main(["report", str(study), "--reps", "100"]) == 0
    return study


def _logged(study: Path) -> dict[int, dict[str, dict[str, float]]]:
    """``seed -> point -> stat -> value`` of what the study's cells logged for the grid."""
    out = {}
    for run in study_runs(study.parent / "out", "real-grid"):
        if role_of(run) != "cell":
            continue
        metrics = run.data.metrics
        out[int(tag_of(run, "seed"))] = {
            p: {
                s: metrics[metric_key("grid", p, s)]
                for s in ("return_mean", "length_mean", "distance_mean")
            }
            for p in POINTS
        }
    assert sorted(out) == list(range(SEEDS))
    return out


def test_the_grid_table_holds_each_runs_minimum_over_the_points_it_logged(
    real_grid_study: Path,
) -> None:
    logged = _logged(real_grid_study)
    table = pd.read_csv(real_grid_study.parent / "out" / "report" / "tables" / "grid.csv")
    (row,) = table.itertuples()
    assert (row.algorithm, row.env, row.points, row.runs) == ("ppo", "Hopper-v5", 8, SEEDS)
    worst = {s: min(POINTS, key=lambda p, s=s: logged[s][p]["return_mean"]) for s in logged}
    minima = [logged[s][worst[s]]["return_mean"] for s in sorted(logged)]
    means = [np.mean([logged[s][p]["return_mean"] for p in POINTS]) for s in sorted(logged)]
    # Two runs: the IQM is their mean.
    assert row.worst_mean == pytest.approx(np.mean(minima), rel=1e-12)
    assert row.worst_iqm == pytest.approx(np.mean(minima), rel=1e-12)
    assert row.grid_mean_iqm == pytest.approx(np.mean(means), rel=1e-12)
    assert row.worst_iqm_low <= row.worst_iqm <= row.worst_iqm_high
    assert row.worst_point in set(worst.values())
    lengths = [logged[s][worst[s]]["length_mean"] for s in sorted(logged)]
    distances = [logged[s][worst[s]]["distance_mean"] for s in sorted(logged)]
    assert row.worst_length == pytest.approx(np.mean(lengths), rel=1e-12)
    assert row.worst_distance == pytest.approx(np.mean(distances), rel=1e-12)
    # The study's parent run carries the same numbers, as the report computed them.
    (parent,) = study_runs(real_grid_study.parent / "out", "real-grid", "study")
    shown = parent.data.metrics
    for name, column in (("grid_worst_iqm", "worst_iqm"), ("grid_mean_iqm", "grid_mean_iqm")):
        for suffix in ("", "_low", "_high"):
            value = getattr(row, f"{column}{suffix}")
            assert shown[f"{name}{suffix}/ppo/Hopper-v5"] == pytest.approx(value, rel=1e-9)


def test_the_report_has_the_grid_section_and_its_heatmaps(real_grid_study: Path) -> None:
    report = real_grid_study.parent / "out" / "report"
    text = (report / "report.md").read_text()
    section = text.split("## Robustness grid\n", 1)[1].split("\n## ", 1)[0]
    assert "gravity x0.5, x1; mass x1, x2; friction x1, x2: 8 points, 2 episodes per point" in (
        section
    )
    assert "minimum over the grid's points of its mean return" in section
    assert "](figures/grid_Hopper-v5.png)" in section
    for ext in ("png", "pdf"):
        assert (report / "figures" / f"grid_Hopper-v5.{ext}").stat().st_size > 0
    provenance = json.loads((report / "provenance.json").read_text())
    assert provenance["evaluate_grid"] == {
        "gravity": [1.0, 0.5],
        "mass": [1.0, 2.0],
        "friction": [1.0, 2.0],
        "episodes": EPISODES,
        "environments": None,
    }
    robustness = text.split("## Robustness\n", 1)[1].split("\n## ", 1)[0]
    # Hopper-v5 reports its forward distance, so the text says whether the policies move.
    assert "barely move (mean forward distance under 1 m)" in robustness or (
        "Every policy moves" in robustness
    )


@pytest.fixture(scope="module")
def seed_0_cell(real_grid_study: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """``(latest metrics, artifact folder)`` of the seed-0 cell: its ``evaluation.csv``,
    ``grid_evaluation.csv`` and checkpoint, downloaded from the store."""
    client = MlflowClient(store_uri(real_grid_study.parent / "out"))
    (cell,) = [
        run
        for run in study_runs(real_grid_study.parent / "out", "real-grid")
        if role_of(run) == "cell" and tag_of(run, "seed") == "0"
    ]
    folder = tmp_path_factory.mktemp("seed_0_artifacts")
    for name in ("evaluation.csv", "grid_evaluation.csv", "checkpoint.pt"):
        client.download_artifacts(cell.info.run_id, name, str(folder))
    return cell.data.metrics, folder


def _table(folder: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(io.StringIO((folder / name).read_text()), dtype={"perturbation": str})


def test_every_grid_point_is_logged_from_its_own_episodes(seed_0_cell: tuple) -> None:
    metrics, folder = seed_0_cell
    episodes = _table(folder, "grid_evaluation.csv")
    assert list(episodes["perturbation"].unique()) == list(POINTS)  # the grid's order
    for point in POINTS:
        rows = episodes[episodes["perturbation"] == point]
        assert len(rows) == EPISODES
        returns = rows["return"].to_numpy()
        assert metrics[metric_key("grid", point, "return_mean")] == pytest.approx(returns.mean())
        assert metrics[metric_key("grid", point, "return_std")] == pytest.approx(returns.std())
        length = rows["length"].mean()
        assert metrics[metric_key("grid", point, "length_mean")] == pytest.approx(length)
        distance = rows["distance"].mean()
        assert metrics[metric_key("grid", point, "distance_mean")] == pytest.approx(distance)


def test_each_point_is_evaluated_under_its_own_dynamics(seed_0_cell: tuple) -> None:
    _, folder = seed_0_cell
    agent = load_checkpoint(folder / "checkpoint.pt").agent
    episodes = _table(folder, "grid_evaluation.csv")
    returns = {}
    for point in POINTS:
        env = EnvSpec("Hopper-v5", parse_perturbation(point), num_envs=2)
        again = evaluate(agent, env, EPISODES, seed=0 + EVAL_SEED_OFFSET)
        logged = episodes[episodes["perturbation"] == point]
        np.testing.assert_allclose(logged["return"], again.returns, rtol=1e-12)
        np.testing.assert_array_equal(logged["length"], again.lengths)
        np.testing.assert_allclose(logged["distance"], again.distances, rtol=1e-12)
        returns[point] = tuple(again.returns)
    # Same seeds and policy: every perturbed point's episodes differ from the nominal ones.
    assert all(returns[p] != returns["nominal"] for p in POINTS if p != "nominal")


def test_the_final_evaluation_logs_the_forward_distance_of_its_episodes(
    seed_0_cell: tuple,
) -> None:
    metrics, folder = seed_0_cell
    final = _table(folder, "evaluation.csv")
    assert len(final) == EPISODES
    assert final["distance"].notna().all()
    assert metrics["final/nominal/distance_mean"] == pytest.approx(final["distance"].mean())
    assert metrics["final/nominal/length_mean"] == pytest.approx(final["length"].mean())
