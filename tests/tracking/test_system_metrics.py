"""Each cell's run records MLflow's system metrics by default, and none with
``system_metrics: false``: two tiny studies through the real CLI on real sqlite stores."""

from __future__ import annotations

from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from study_helpers import store_uri, study_runs, write_study

from gppo.cli import main

#: What MLflow's CPU monitor records on every machine (GPU metrics only where there is one).
EVERYWHERE = ("system/cpu_utilization_percentage", "system/system_memory_usage_megabytes")


def _cells(root: Path, setting: str) -> list[tuple[MlflowClient, str]]:
    study = write_study(root, name="sysmetrics", evaluate="[nominal]", extra=f"{setting}\n")
    assert main(["run", str(study)]) == 0
    client = MlflowClient(store_uri(root / "out"))
    runs = study_runs(root / "out", "sysmetrics", "cell")
    assert len(runs) == 2
    return [(client, r.info.run_id) for r in runs]


@pytest.fixture(autouse=True)
def _sample_often(monkeypatch: pytest.MonkeyPatch) -> None:
    # MLflow's own setting, read by the monitor in each worker (started with this environment):
    # a sample every 50 ms, so that a run of a second has several.
    monkeypatch.setenv("MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL", "0.05")


@pytest.mark.timeout(120)
def test_each_cell_records_its_system_metrics_by_default(tmp_path: Path) -> None:
    for client, run_id in _cells(tmp_path, ""):
        run = client.get_run(run_id)
        for key in EVERYWHERE:
            assert key in run.data.metrics, f"the cell's run has no {key}"
            history = client.get_metric_history(run_id, key)
            # One point per sample, stepped 0, 1, 2, ... while the run was RUNNING.
            assert sorted(m.step for m in history) == list(range(len(history)))
            assert all(run.info.start_time <= m.timestamp for m in history), key
            assert all(m.timestamp <= (run.info.end_time or 0) for m in history), key
        assert run.data.metrics["system/system_memory_usage_megabytes"] > 0


@pytest.mark.timeout(120)
def test_system_metrics_false_records_none(tmp_path: Path) -> None:
    for client, run_id in _cells(tmp_path, "system_metrics: false"):
        metrics = client.get_run(run_id).data.metrics
        assert "final/nominal/return_mean" in metrics  # the run itself is recorded
        assert not [k for k in metrics if k.startswith("system/")], sorted(metrics)
