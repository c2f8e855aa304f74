"""The tracking store's own records: a cell's state derived from its runs, and MLflow's runs
turned into :class:`~gppo.tracking.records.RunRecord` at the store's door (a real sqlite store)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gppo.tracking.records import MetricPoint, RunRecord, by_hash, cell_state, newest
from gppo.tracking.store import Store
from gppo.tracking.tags import HASH, PARENT, ROLE, role_filter, tag


def _run(run_id: str, status: str, start: int | None, config_hash: str = "h") -> RunRecord:
    return RunRecord(run_id, f"cell-{run_id}", status, start, None, True, "", {HASH: config_hash})


def test_a_cell_without_runs_is_named_by_the_caller() -> None:
    assert cell_state([]) == ("new", None)
    assert cell_state([], none="missing") == ("missing", None)


def test_a_cell_is_finished_by_its_newest_finished_run_whatever_came_after() -> None:
    old, new = _run("a", "FINISHED", 1), _run("b", "FINISHED", 5)
    failed_later = _run("c", "FAILED", 9)
    assert cell_state([old, failed_later, new]) == ("FINISHED", new)


def test_an_unfinished_cell_has_its_newest_run_s_status_and_no_result() -> None:
    runs = [_run("a", "FAILED", 1), _run("b", "KILLED", 7), _run("c", "RUNNING", None)]
    assert cell_state(runs) == ("KILLED", None)
    assert newest(runs).run_id == "b"  # a run without a start time counts as the oldest


def test_runs_are_grouped_by_their_config_hash_in_order() -> None:
    runs = [_run("a", "FAILED", 1, "x"), _run("b", "FINISHED", 2, "y"), _run("c", "FAILED", 3, "x")]
    assert {k: [r.run_id for r in v] for k, v in by_hash(runs).items()} == {
        "x": ["a", "c"],
        "y": ["b"],
    }


def test_the_store_hands_out_records_not_mlflow_entities(tmp_path: Path) -> None:
    store = Store(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert store.find_experiment("records") is None
    experiment_id = store.experiment("records")
    assert store.find_experiment("records") == experiment_id
    parent = store.create_run(experiment_id, {ROLE: "study"}, "records")
    cell = store.create_run(experiment_id, {ROLE: "cell", HASH: "abc", PARENT: parent}, "c/1")
    points = [MetricPoint("loss", 0.5, 1000, 10), MetricPoint("loss", 0.25, 1001, 20)]
    store.log_batch(cell, points, params={"lr": 0.1}, tags={tag("seed"): "1"})
    store.terminate(cell, "FINISHED")

    (record,) = store.runs(experiment_id, role_filter("cell"))
    assert isinstance(record, RunRecord)
    assert (record.run_id, record.name, record.status) == (cell, "c/1", "FINISHED")
    assert (record.config_hash, record.parent_run_id, record.active) == ("abc", parent, True)
    assert record.params == {"lr": "0.1"}
    assert record.metrics == {"loss": 0.25}  # the latest point, as MLflow shows it
    assert record.tags[tag("seed")] == "1"
    assert record.start_time is not None
    assert record.end_time is not None
    assert record.artifact_uri
    assert store.metric_history(cell, "loss") == points
    assert store.get_run(cell) == record
    assert store.get_run("0" * 32) is None
    assert {h: [r.run_id for r in v] for h, v in store.cell_runs(experiment_id).items()} == {
        "abc": [cell]
    }
    store.delete(cell)
    deleted = store.get_run(cell)
    assert deleted is not None
    assert not deleted.active
    assert store.cell_runs(experiment_id) == {}


@pytest.mark.parametrize("status", ["FAILED", "KILLED"])
def test_an_ended_run_keeps_its_status_in_its_record(tmp_path: Path, status: str) -> None:
    store = Store(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment_id = store.experiment("ended")
    run_id = store.create_run(experiment_id, {ROLE: "cell", HASH: "h"}, "c/0")
    store.terminate(run_id, status)
    assert cell_state(store.cell_runs(experiment_id)["h"]) == (status, None)
