"""The robustness grid's report on a store written by a real (tiny) study, not a hand-built one.

``gppo-study run`` trains and evaluates the cells, which log ``grid/<point>/<stat>`` for every
point of a gravity x mass x friction grid; ``gppo-study report`` reads them back. A metric
renamed on either side, a point read under another point's name or a worst case taken over the
wrong thing leaves the grid table off the numbers the cells logged and fails here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from gppo.cli import main
from gppo.study.tracking import metric_key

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
evaluation: {{episodes: 2}}
evaluate_grid: {{gravity: [1, 0.5], mass: [1, 2], friction: [1, 2], episodes: 2}}
executor: {{kind: local, workers: 1}}
system_metrics: false
""")
    assert main(["run", str(study)]) == 0
    assert main(["report", str(study), "--reps", "100"]) == 0
    return study


def _logged(study: Path) -> dict[int, dict[str, dict[str, float]]]:
    """``seed -> point -> stat -> value`` of what the study's cells logged for the grid."""
    client = MlflowClient(f"sqlite:///{study.parent / 'out' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("real-grid")
    assert experiment is not None
    out = {}
    for run in client.search_runs([experiment.experiment_id]):
        if run.data.tags.get("gppo.role") != "cell":
            continue
        metrics = run.data.metrics
        out[int(run.data.tags["gppo.seed"])] = {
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
    robustness = text.split("## Robustness\n", 1)[1].split("\n## ", 1)[0]
    # Hopper-v5 reports its forward distance, so the text says whether the policies move.
    assert "barely move (mean forward distance under 1 m)" in robustness or (
        "Every policy moves" in robustness
    )
