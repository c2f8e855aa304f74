"""The evaluation grid of a real (tiny) study: every grid point evaluated, logged and kept.

A Hopper-v5 study with a 2 x 2 grid over gravity and friction runs for real through
``gppo-study run``; what its cell logged to MLflow (``grid/<point>/<stat>``, the per-episode
``grid_evaluation.csv``, and the final evaluation's forward distance) is held against the
episode tables it wrote and against a fresh evaluation of its saved agent under each point's
dynamics: a point evaluated under the wrong dynamics, a metric logged under the wrong point
or a distance summarised wrongly fails here.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from gppo.checkpoint import load_checkpoint
from gppo.cli import main
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET
from gppo.study.tracking import metric_key

POINTS = ("nominal", "friction=2", "gravity=0.5", "gravity=0.5,friction=2")
EPISODES = 2


@pytest.fixture(scope="module")
def grid_cell(tmp_path_factory: pytest.TempPathFactory) -> tuple[MlflowClient, str, Path]:
    """``(client, run id, artifact folder)`` of the one cell of a tiny Hopper-v5 study with a
    gravity x friction grid."""
    root = tmp_path_factory.mktemp("grid_study")
    study = root / "study.yaml"
    study.write_text(f"""\
name: grid
output: {root / "out"}
seeds: [3]
algorithms:
  - {{name: ppo, overrides: {{rollout_steps: 64, minibatch_size: 64, epochs: 1, hidden: [8]}}}}
environments:
  - {{id: Hopper-v5, steps: 128, num_envs: 2}}
evaluation: {{episodes: 3}}
evaluate_grid: {{gravity: [1, 0.5], friction: [1, 2], episodes: {EPISODES}}}
executor: {{kind: local, workers: 1}}
system_metrics: false
""")
    assert main(["run", str(study)]) == 0
    client = MlflowClient(f"sqlite:///{root / 'out' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("grid")
    assert experiment is not None
    (cell,) = [
        run
        for run in client.search_runs([experiment.experiment_id])
        if run.data.tags.get("gppo.role") == "cell"
    ]
    assert cell.info.status == "FINISHED"
    folder = root / "artifacts"
    folder.mkdir()
    for name in ("evaluation.csv", "grid_evaluation.csv", "checkpoint.pt"):
        client.download_artifacts(cell.info.run_id, name, str(folder))
    return client, cell.info.run_id, folder


def _table(folder: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(io.StringIO((folder / name).read_text()), dtype={"perturbation": str})


def test_every_grid_point_is_logged_from_its_own_episodes(
    grid_cell: tuple[MlflowClient, str, Path],
) -> None:
    client, run_id, folder = grid_cell
    metrics = client.get_run(run_id).data.metrics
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


def test_each_point_is_evaluated_under_its_own_dynamics(
    grid_cell: tuple[MlflowClient, str, Path],
) -> None:
    _, _, folder = grid_cell
    agent = load_checkpoint(folder / "checkpoint.pt").agent
    episodes = _table(folder, "grid_evaluation.csv")
    returns = {}
    for point in POINTS:
        env = EnvSpec("Hopper-v5", parse_perturbation(point), num_envs=2)
        again = evaluate(agent, env, EPISODES, seed=3 + EVAL_SEED_OFFSET)
        logged = episodes[episodes["perturbation"] == point]
        np.testing.assert_allclose(logged["return"], again.returns, rtol=1e-12)
        np.testing.assert_array_equal(logged["length"], again.lengths)
        np.testing.assert_allclose(logged["distance"], again.distances, rtol=1e-12)
        returns[point] = tuple(again.returns)
    # The dynamics differ between points, so do the episodes (the same seeds and policy).
    assert len(set(returns.values())) == len(POINTS)


def test_the_final_evaluation_logs_the_forward_distance_of_its_episodes(
    grid_cell: tuple[MlflowClient, str, Path],
) -> None:
    client, run_id, folder = grid_cell
    metrics = client.get_run(run_id).data.metrics
    final = _table(folder, "evaluation.csv")
    assert len(final) == 3
    assert final["distance"].notna().all()
    assert metrics["final/nominal/distance_mean"] == pytest.approx(final["distance"].mean())
    assert metrics["final/nominal/length_mean"] == pytest.approx(final["length"].mean())
