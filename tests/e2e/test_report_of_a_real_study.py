"""``gppo-study report`` on a store written by a real (tiny) study, not a hand-built one.

The report's other tests (tests/analysis/test_report.py) read a synthetic store whose metric
names come from :mod:`gppo.analysis.frames`; here the engine and the study's cells write the store
themselves, so a metric renamed on either side (what the cells log, what the report reads)
leaves the report without data and fails this test.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from study_helpers import PPO_AND_GPPO, role_of, store_uri, study_runs, tag_of, write_study

from gppo.analysis.frames import GPPO_UNCERTAINTY, TRAIN_RETURN
from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

ALGORITHMS = ("gppo", "ppo")
VARIANTS = {"nominal": "nominal", "gravity=0.5": "gravity:0.5"}  # as evaluated, as logged
SEEDS = 2


@pytest.fixture(scope="module")
def real_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """GPPO and PPO, 2 seeds, 400 Pendulum-v1 steps on 2 envs (one 200-step episode each),
    run by ``gppo-study run`` and reported by ``gppo-study report``."""
    root = tmp_path_factory.mktemp("real_report")
    study = write_study(
        root,
        name="real",
        seeds=SEEDS,
        algorithms=PPO_AND_GPPO,
    )

    assert main(["run", str(study)]) == 0
    assert main(["report", str(study), "--reps", "100"]) == 0
    return study


def _cells(study: Path) -> dict[tuple[str, int], tuple[MlflowClient, str, dict[str, float]]]:
    """``(algorithm, seed) -> (client, run id, latest metrics)`` of the study's cell runs."""
    client = MlflowClient(store_uri(study.parent / "out"))
    out = {}
    for run in study_runs(study.parent / "out", "real"):
        if role_of(run) == "cell":
            key = (tag_of(run, "algorithm"), int(tag_of(run, "seed")))
            out[key] = (client, run.info.run_id, run.data.metrics)
    assert sorted(out) == [(a, s) for a in ALGORITHMS for s in range(SEEDS)]
    return out


def _logged_finals(study: Path, variant: str) -> dict[str, list[float]]:
    """Per algorithm, the final mean returns on ``variant`` that its cells logged."""
    finals: dict[str, list[float]] = {a: [] for a in ALGORITHMS}
    for (algorithm, _), (_, _, metrics) in sorted(_cells(study).items()):
        finals[algorithm].append(metrics[f"final/{VARIANTS[variant]}/return_mean"])
    return finals


def _markdown_rows(path: Path) -> list[list[str]]:
    """The body rows of the first Markdown table in ``path``, as cell texts."""
    lines = [line for line in path.read_text().splitlines() if line.startswith("|")]
    assert len(lines) >= 3, f"{path.name} holds no table"
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


def test_the_final_table_holds_the_returns_the_cells_logged(real_study: Path) -> None:
    report = real_study.parent / "out" / "report"
    finals = _logged_finals(real_study, "nominal")
    final = pd.read_csv(report / "tables" / "final.csv").set_index("algorithm")
    assert sorted(final.index) == sorted(ALGORITHMS)
    assert set(final["env"]) == {"Pendulum-v1"}
    for algorithm, values in finals.items():
        row = final.loc[algorithm]
        assert row["runs"] == SEEDS
        # Two runs on one task: the mean, the median and the IQM are all their mean.
        for column in ("mean", "median", "iqm"):
            assert row[column] == pytest.approx(np.mean(values), rel=1e-9), column
        assert row["iqm_low"] <= row["iqm"] <= row["iqm_high"]
        assert row["iqm_low"] < row["iqm_high"], "the two seeds' returns differ: a CI width"
    rows = {r[0]: r for r in _markdown_rows(report / "tables" / "final.md")}
    assert sorted(rows) == sorted(ALGORITHMS)
    for algorithm, values in finals.items():
        assert rows[algorithm][1] == "Pendulum-v1"
        assert rows[algorithm][2] == f"{SEEDS}/{SEEDS}"
        assert rows[algorithm][3].startswith(f"{np.mean(values):.1f} ["), rows[algorithm]


def test_the_robustness_table_holds_each_evaluated_variant(real_study: Path) -> None:
    robust = pd.read_csv(real_study.parent / "out" / "report" / "tables" / "robustness.csv")
    assert len(robust) == len(ALGORITHMS) * len(VARIANTS)
    for variant in VARIANTS:
        for algorithm, values in _logged_finals(real_study, variant).items():
            (row,) = robust[
                (robust["algorithm"] == algorithm) & (robust["eval_perturbation"] == variant)
            ].itertuples()
            assert row.runs == SEEDS
            assert row.mean == pytest.approx(np.mean(values), rel=1e-9), (algorithm, variant)


def test_the_curves_are_the_metrics_the_cells_logged(real_study: Path) -> None:
    """Training returns for both algorithms and GPPO's uncertainty metrics for GPPO: each curve
    the report draws is made of points the cells logged under the name the report reads."""
    curves = pd.read_csv(real_study.parent / "out" / "report" / "tables" / "curves.csv")
    cells = _cells(real_study)
    expected = {"gppo": {TRAIN_RETURN, *GPPO_UNCERTAINTY}, "ppo": {TRAIN_RETURN}}
    for algorithm, metrics in expected.items():
        drawn = set(curves[curves["algorithm"] == algorithm]["metric"])
        assert drawn == metrics, f"{algorithm}: curves of {sorted(drawn)}"
        for metric in metrics:
            logged = [
                m.value
                for seed in range(SEEDS)
                for m in cells[(algorithm, seed)][0].get_metric_history(
                    cells[(algorithm, seed)][1], metric
                )
            ]
            assert logged, f"{algorithm}'s cells logged no {metric}"
            points = curves[(curves["algorithm"] == algorithm) & (curves["metric"] == metric)]
            assert set(points["runs"]) == {SEEDS}
            tolerance = 1e-9 * max(1.0, max(abs(v) for v in logged))
            assert points["point"].between(min(logged) - tolerance, max(logged) + tolerance).all()


def test_the_report_has_its_sections_and_figures(real_study: Path) -> None:
    report = real_study.parent / "out" / "report"
    text = (report / "report.md").read_text()
    headings = [line[3:] for line in text.splitlines() if line.startswith("## ")]
    for heading in ("Final performance", "Robustness", "Learning curves", "Provenance"):
        assert heading in headings, headings
    assert "100 resamples" in text
    assert "4 planned runs, 2 algorithms x 1 task x 2 seeds; all finished and are used" in text
    assert "(`final/nominal/return_mean`)" in text  # the metric named is the one the cells log
    for figure in ("learning_curves", "robustness", "gppo_uncertainty"):
        assert f"](figures/{figure}.png)" in text, figure
        assert (report / "figures" / f"{figure}.png").stat().st_size > 0
    runs = pd.read_csv(report / "tables" / "runs.csv")
    assert len(runs) == len(ALGORITHMS) * SEEDS
    assert set(runs["status"]) == {"FINISHED"}
    assert set(runs["env_steps"]) == {400}
    assert set(runs["train_episodes"]) == {2}  # one 200-step episode on each of 2 envs


def test_each_run_records_its_arithmetic_and_the_report_says_it(real_study: Path) -> None:
    expected = {"gppo": "gradient_products=float32", "ppo": None}  # GPPO's default
    client, _, _ = next(iter(_cells(real_study).values()))
    for (algorithm, _), (_, run_id, _) in _cells(real_study).items():
        tags = client.get_run(run_id).data.tags
        numerics = {k: v for k, v in tags.items() if k.startswith("gppo.numerics.")}
        if expected[algorithm] is None:
            assert numerics == {}
        else:
            name, value = str(expected[algorithm]).split("=")
            assert numerics == {f"gppo.numerics.{name}": value}
    report = real_study.parent / "out" / "report"
    import json

    provenance = json.loads((report / "provenance.json").read_text())
    assert provenance["numerics"] == {"gppo": [expected["gppo"]]}
    text = (report / "report.md").read_text()
    assert "arithmetic of the runs (machine-dependent" in text
    assert f"gppo {expected['gppo']}" in text
