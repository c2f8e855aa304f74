"""A study killed mid-run continues its unfinished cells from their saved training states.

The runner is killed with SIGKILL twice while its cells are training and saving states; the
third run finishes the study. Every cell must end as one FINISHED MLflow run, the same run the
first attempt created (reopened, not replaced), with a metric history equal to that of the same
study run without interruption: every point once, none missing, same values (wall-clock metrics
aside), and the same final evaluation.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from mlflow.tracking import MlflowClient
from study_helpers import role_of, store_uri, study_runs, tag_of

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

#: Metrics that measure wall time, which no resumed run reproduces.
TIMED = ("sps", "time/", "system/")


def _study(folder: Path) -> Path:
    path = folder / "study.yaml"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(f"""\
name: resume
output: {folder / "out"}
seeds: 2
algorithms:
  - {{name: ppo, overrides: {{rollout_steps: 64, hidden: [16, 16]}}}}
environments:
  - {{id: Hopper-v5, steps: 6144, num_envs: 2}}
perturbations: {{train: [nominal], evaluate: [nominal, gravity=0.5]}}
evaluation: {{episodes: 2, every: 1536, periodic_episodes: 1}}
checkpoint: {{every: 1024, seconds: null}}
executor: {{kind: local, workers: 2}}
""")
    return path


def _cells(folder: Path) -> dict[str, Any]:
    """Every cell run of the study (deleted ones too), by MLflow run id."""
    runs = study_runs(folder / "out", "resume", deleted=True)  # ViewType.ALL
    return {r.info.run_id: r for r in runs if role_of(r) == "cell"}


def _history(folder: Path, run: Any) -> dict[str, list[tuple[int, float]]]:
    client = MlflowClient(store_uri(folder / "out"))
    return {
        key: sorted((m.step, m.value) for m in client.get_metric_history(run.info.run_id, key))
        for key in run.data.metrics
        if not key.startswith(TIMED) and "/time/" not in key
    }


def _markers(folder: Path) -> dict[str, int]:
    """Saved states' markers: run id -> env steps reached."""
    out = {}
    for path in (folder / "out" / "states").glob("*.json"):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):  # replaced while read
            continue
        out[data["run_id"]] = int(data["env_steps"])
    return out


def _kill_after_progress(study: Path, beyond: dict[str, int]) -> dict[str, int]:
    """Start a runner, wait until some cell saved a state beyond ``beyond``'s steps, SIGKILL
    the runner (its workers die with it), and return the markers at that moment."""
    with (study.parent / "runner.stderr").open("ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gppo.cli", "run", str(study)],
            stdout=subprocess.DEVNULL,
            stderr=log,
            start_new_session=True,
        )
    deadline = time.monotonic() + 90
    try:
        while True:
            markers = _markers(study.parent)
            if any(steps > beyond.get(run, 0) for run, steps in markers.items()):
                break
            if proc.poll() is not None:
                err = (study.parent / "runner.stderr").read_text(errors="replace")[-3000:]
                raise AssertionError(f"the runner ended ({proc.returncode}) too early:\n{err}")
            assert time.monotonic() < deadline, "no cell saved a new state within 90 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return markers


@pytest.mark.timeout(400)
def test_a_study_killed_twice_resumes_every_cell_from_its_state(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reference = _study(tmp_path / "reference")
    assert main(["run", str(reference)]) == 0
    study = _study(tmp_path / "killed")

    first = _kill_after_progress(study, {})
    second = _kill_after_progress(study, first)
    capsys.readouterr()
    assert main(["status", str(study)]) == 0
    shown = capsys.readouterr().out
    assert "saved at" in shown
    for steps in _markers(study.parent).values():  # each unfinished cell's progress is shown
        assert f"{steps:,} steps" in shown
    assert main(["run", str(study)]) == 0

    cells = _cells(study.parent)
    finished = {i: r for i, r in cells.items() if r.info.status == "FINISHED"}
    assert len(finished) == 2
    assert len({tag_of(r, "config_hash") for r in finished.values()}) == 2
    # The runs that saved states were continued, not replaced: same run ids, still active.
    resumed = set(first) | set(second)
    assert resumed <= set(finished), (resumed, set(finished))
    assert all(r.info.lifecycle_stage == "active" for r in finished.values())
    assert not list((study.parent / "out" / "states").glob("*.pt"))  # finished: states gone

    expected = {
        tag_of(r, "config_hash"): _history(reference.parent, r)
        for r in _cells(reference.parent).values()
    }
    for run in finished.values():
        ours = _history(study.parent, run)
        ref = expected[tag_of(run, "config_hash")]
        assert ours.keys() == ref.keys()
        for key in ref:
            assert ours[key] == ref[key], f"{run.info.run_name}: {key}"
