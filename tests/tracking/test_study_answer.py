"""The study's answer on its MLflow parent run, from a real (tiny) study on a real sqlite store.

``gppo-study run`` and ``gppo-study report`` put the headline numbers on the study's parent
run; here they must be the report's own numbers to the last digit, move when the study gains a
seed, and stay one point per key at one step (recomputed, not appended as history).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from mlflow.entities import Run
from mlflow.tracking import MlflowClient
from study_helpers import PPO_AND_GPPO, store_uri, study_runs, write_study

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

VARIANTS = {"nominal": "nominal", "gravity=0.5": "gravity:0.5"}  # as evaluated, as logged


def _write_study(root: Path, seeds: int) -> Path:
    return write_study(
        root,
        name="answer",
        seeds=seeds,
        algorithms=PPO_AND_GPPO,
    )


def _parent(root: Path) -> tuple[MlflowClient, Run]:
    client = MlflowClient(store_uri(root / "out"))
    (parent,) = study_runs(root / "out", "answer", "study")
    return client, parent


def _csv(report: Path, name: str) -> pd.DataFrame:
    # Every digit as written: the report's CSVs hold floats in their shortest exact form.
    return pd.read_csv(report / "tables" / f"{name}.csv", float_precision="round_trip")


def _expected(report: Path) -> dict[str, float]:
    """The headline metrics as the report's own tables hold them."""
    out = {}
    for r in _csv(report, "robustness").itertuples():
        where = f"{r.algorithm}/{r.env}/{VARIANTS[r.eval_perturbation]}"
        out |= {f"iqm/{where}": r.iqm, f"iqm_low/{where}": r.low, f"iqm_high/{where}": r.high}
    improvement = _csv(report, "improvement")
    for r in improvement[improvement["task"] == "all tasks"].itertuples():
        out[f"p_improvement/{r.x}/{r.y}"] = r.point
        out[f"p_improvement_low/{r.x}/{r.y}"] = r.low
        out[f"p_improvement_high/{r.x}/{r.y}"] = r.high
    for r in _csv(report, "seeds").itertuples():
        out[f"seeds_separation/{r.first}/{r.second}/{r.task}"] = r.separation_at_largest
        if r.seeds:
            out[f"seeds_needed/{r.first}/{r.second}/{r.task}"] = float(r.seeds)
    return out


def _check_against_report(root: Path, seeds: int) -> dict[str, float]:
    """The parent run's metrics are the report's tables, digit for digit, each key one value at
    step 0; the final table's IQM column is the nominal rows. Returns the metrics."""
    report = root / "out" / "report"
    client, parent = _parent(root)
    metrics = {k: v for k, v in parent.data.metrics.items() if not k.startswith("system/")}
    expected = _expected(report)
    # IQMs of 2 algorithms x 2 variants with CIs, P(improvement) with its CI, the seeds of
    # the one pair (its separation share, and the count where one separates).
    assert len(expected) in (2 * 2 * 3 + 3 + 1, 2 * 2 * 3 + 3 + 2), sorted(expected)
    assert metrics == expected
    for r in _csv(report, "final").itertuples():
        assert r.runs == seeds
        for name, value in (("iqm", r.iqm), ("iqm_low", r.iqm_low), ("iqm_high", r.iqm_high)):
            assert metrics[f"{name}/{r.algorithm}/{r.env}/nominal"] == value, name
    for key in metrics:
        steps = {m.step for m in client.get_metric_history(parent.info.run_id, key)}
        assert steps == {0}, f"{key} was logged at steps {sorted(steps)}: a history, not a value"
    tags = parent.data.tags
    assert (tags["gppo.answer.by"], tags["gppo.answer.reps"]) == ("report", "1000")
    assert tags["gppo.answer.runs"] == str(2 * seeds)
    top = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"report.html", "report.md", "tables", "figures", "provenance.json"} <= top, top
    return metrics


@pytest.mark.timeout(300)
def test_the_parent_run_carries_the_reports_numbers_and_follows_the_study(tmp_path: Path) -> None:
    study = _write_study(tmp_path, seeds=2)
    assert main(["run", str(study)]) == 0
    _, parent = _parent(tmp_path)
    assert parent.data.tags["gppo.answer.by"] == "run"
    assert parent.data.tags["gppo.answer.reps"] == "2000"
    drafted = {k for k in parent.data.metrics if not k.startswith("system/")}
    assert "iqm/gppo/Pendulum-v1/gravity:0.5" in drafted
    assert "p_improvement/ppo/gppo" in drafted

    assert main(["report", str(study), "--reps", "1000"]) == 0
    before = _check_against_report(tmp_path, seeds=2)
    assert drafted == set(before)

    # The study grows by a seed: run its two new cells, report again.
    _write_study(tmp_path, seeds=3)
    assert main(["run", str(study)]) == 0
    assert main(["report", str(study), "--reps", "1000"]) == 0
    after = _check_against_report(tmp_path, seeds=3)
    moved = [k for k in after if after[k] != before[k]]
    assert any(k.startswith("iqm/") for k in moved), "a third seed left every IQM unchanged"
