"""The study runner end to end, on a real sqlite MLflow store and real worker processes."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import study_helpers
from mlflow.tracking import MlflowClient
from processes import kill_group, session_members, start_cli, wait_until
from study_helpers import store_uri, study_runs, tag_of

from gppo.checkpoint import load_checkpoint
from gppo.cli import main
from gppo.envs import EnvSpec, parse_perturbation
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET
from gppo.spec import expand, load_study
from gppo.tracking.results import load_results
from gppo.tracking.tags import ROLE, metric_key

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

PPO = "{rollout_steps: 64, hidden: [16, 16]}"
DDPG = "{start_steps: 100, update_after: 50, batch_size: 16, hidden: [16, 16]}"
GPPO_SMALL = "{rollout_steps: 64, num_inducing: 8, num_sigma_points: 2, minibatch_size: 64}"
GPPO_DIVERGES = (
    "{lr: 1000000.0, rollout_steps: 64, num_inducing: 8, num_sigma_points: 2, "
    "minibatch_size: 64, target_kl: null}"
)


def write_study(
    tmp_path: Path, algorithms: str, steps: int = 512, seeds: int = 2, workers: int = 2
) -> Path:
    """A tiny study named ``e2e`` with periodic evaluations every 256 steps."""
    return study_helpers.write_study(
        tmp_path,
        name="e2e",
        algorithms=algorithms,
        steps=steps,
        seeds=seeds,
        workers=workers,
        evaluation="{episodes: 2, every: 256, periodic_episodes: 1}",
    )


def cell_runs(tmp_path: Path) -> list:  # type: ignore[type-arg]
    return study_runs(tmp_path / "out", "e2e", "cell")


def test_runs_every_cell_once_and_a_rerun_skips_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write_study(
        tmp_path, f"  - {{name: ppo, overrides: {PPO}}}\n  - {{name: ddpg, overrides: {DDPG}}}"
    )
    assert main(["run", str(study)]) == 0
    runs = cell_runs(tmp_path)
    assert len(runs) == 4
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert len({tag_of(r, "config_hash") for r in runs}) == 4
    names = sorted(r.info.run_name for r in runs)
    assert names == [
        "ddpg/Pendulum-v1/nominal/seed=0",
        "ddpg/Pendulum-v1/nominal/seed=1",
        "ppo/Pendulum-v1/nominal/seed=0",
        "ppo/Pendulum-v1/nominal/seed=1",
    ]
    client = MlflowClient(store_uri(tmp_path / "out"))
    one = runs[0]
    assert one.data.params["config.gamma"] == "0.99"
    assert "final/gravity:0.5/return_mean" in one.data.metrics
    assert client.get_metric_history(one.info.run_id, "eval/nominal/return_mean")
    artifacts = {a.path for a in client.list_artifacts(one.info.run_id)}
    assert {"config.json", "evaluation.csv", "checkpoint.pt", "run.log"} <= artifacts
    # Artifacts live in the study folder beside the sqlite store, so the folder travels whole.
    assert len(list((tmp_path / "out" / "artifacts").rglob("checkpoint.pt"))) == 4
    capsys.readouterr()

    assert main(["run", str(study)]) == 0  # nothing left to do
    assert "4 already finished (skipped)" in capsys.readouterr().out
    assert len(cell_runs(tmp_path)) == 4

    assert main(["status", str(study)]) == 0
    assert "4 FINISHED" in capsys.readouterr().out


def test_status_of_a_study_never_run_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write_study(tmp_path, f"  - {{name: ppo, overrides: {PPO}}}")
    assert main(["status", str(study)]) == 0
    assert "2 new" in capsys.readouterr().out
    assert not (tmp_path / "out").exists()


def test_a_failing_run_is_recorded_and_the_others_go_on(tmp_path: Path) -> None:
    study = write_study(
        tmp_path,
        f"  - {{name: ppo, overrides: {PPO}}}\n  - {{name: gppo, overrides: {GPPO_DIVERGES}}}",
        seeds=1,
    )
    assert main(["run", str(study)]) == 1
    runs = {tag_of(r, "algorithm"): r for r in cell_runs(tmp_path)}
    assert runs["ppo"].info.status == "FINISHED"
    assert runs["gppo"].info.status == "FAILED"
    client = MlflowClient(store_uri(tmp_path / "out"))
    local = client.download_artifacts(runs["gppo"].info.run_id, "traceback.txt", str(tmp_path))
    assert "NumericalError" in Path(local).read_text()

    # Fixing the config and rerunning replaces the failed run: still one run per cell.
    study.write_text(
        study.read_text().replace(
            GPPO_DIVERGES,
            GPPO_SMALL,
        )
    )
    assert main(["run", str(study)]) == 0
    runs_after = cell_runs(tmp_path)
    assert Counter(tag_of(r, "algorithm") for r in runs_after) == {"ppo": 1, "gppo": 1}
    assert {r.info.status for r in runs_after} == {"FINISHED"}


def test_a_bad_study_file_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write_study(tmp_path, "  - {name: ppo, overrides: {polcy_lr: 1}}")
    assert main(["run", str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "study.yaml:" in err
    assert "polcy_lr" in err
    assert not (tmp_path / "out").exists()


def _running_cells(db: Path) -> int:
    """Cells in status RUNNING, read straight from the sqlite file.

    Read-only on purpose: opening a half-created store with MLflow would run its migrations
    alongside the runner's, which is not what this test is about.
    """
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
            (count,) = conn.execute(
                "SELECT count(*) FROM runs r JOIN tags t ON t.run_uuid = r.run_uuid "
                "WHERE t.key = ? AND t.value = 'cell' AND r.status = 'RUNNING'",
                (ROLE,),
            ).fetchone()
    except sqlite3.OperationalError:  # no file or no tables yet, or locked for a moment
        return 0
    return int(count)


#: Seconds to wait for a condition the runner must meet (a cell running, its processes gone),
#: well under the interrupted-study test's own limit.
WAIT_S = 60


def _wait_until_the_runners_processes_are_gone(sid: int) -> None:
    """A SIGKILLed runner's workers die with it (PR_SET_PDEATHSIG), but a moment later: wait
    until no process of the runner's session is left, so none still writes to the store."""
    deadline = time.monotonic() + WAIT_S
    while members := session_members(sid):
        if time.monotonic() > deadline:
            raise AssertionError(f"the runner's processes {members} still live after {WAIT_S} s")
        time.sleep(0.05)


@pytest.mark.timeout(240)  # waits (up to WAIT_S each), then a full study of 3 cells
@pytest.mark.parametrize("how", ["SIGKILL", "SIGINT", "SIGTERM", "SIGTERM-group"])
def test_an_interrupted_study_completes_on_the_next_run(tmp_path: Path, how: str) -> None:
    """kill -9 (or Ctrl-C, or SIGTERM to the runner as ``kill`` sends it or to its whole group
    as systemd and Slurm do) mid-study, run again: exactly one FINISHED run per cell.

    The signal is sent as soon as the store shows a cell RUNNING; a cell lasts seconds (4000
    steps), so it lands mid-cell, with the third cell still queued behind the two workers."""
    study = write_study(tmp_path, f"  - {{name: ppo, overrides: {PPO}}}", steps=4000, seeds=3)
    log = tmp_path / "runner.log"  # stdout and stderr: a failed wait shows why the runner ended
    proc = start_cli(["run", str(study)], log)
    try:
        db = tmp_path / "out" / "mlflow.db"
        wait_until(lambda: _running_cells(db) > 0, "a cell running", proc, WAIT_S, log, 0.1)
        if how == "SIGKILL":
            os.kill(proc.pid, signal.SIGKILL)  # the runner only: its workers die with it
        elif how == "SIGTERM":
            os.kill(proc.pid, signal.SIGTERM)  # the runner only, as `kill PID` does
        elif how == "SIGTERM-group":
            os.killpg(proc.pid, signal.SIGTERM)  # every process of the group
        else:
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends
        code = proc.wait(timeout=WAIT_S)
        _wait_until_the_runners_processes_are_gone(proc.pid)
    finally:
        kill_group(proc)
    if how != "SIGKILL":
        assert code == (130 if how == "SIGINT" else 143)
        statuses = {r.info.status for r in cell_runs(tmp_path)}
        assert "RUNNING" not in statuses  # interrupted cells were marked KILLED
        assert "KILLED" in statuses
    assert main(["run", str(study)]) == 0
    runs = cell_runs(tmp_path)
    assert len(runs) == 3
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert len({tag_of(r, "config_hash") for r in runs}) == 3


def test_one_algorithm_under_two_labels_is_two_rows_of_the_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An ablation's shape: PPO twice, once as itself and once labelled with other overrides;
    the runs are named and tagged by label and the report compares the labels."""
    study = write_study(
        tmp_path,
        f"  - {{name: ppo, overrides: {PPO}}}\n"
        f"  - {{name: ppo, label: ppo-narrow, overrides: {{rollout_steps: 64, hidden: [4]}}}}",
        steps=256,
        seeds=1,
    )
    assert main(["run", str(study)]) == 0
    runs = {r.info.run_name: r for r in cell_runs(tmp_path)}
    assert sorted(runs) == [
        "ppo-narrow/Pendulum-v1/nominal/seed=0",
        "ppo/Pendulum-v1/nominal/seed=0",
    ]
    narrow = runs["ppo-narrow/Pendulum-v1/nominal/seed=0"].data
    assert narrow.tags["gppo.algorithm"] == "ppo"
    assert narrow.tags["gppo.label"] == "ppo-narrow"
    assert narrow.params["config.hidden"] == "(4,)"
    assert main(["report", str(study), "--quick", "--out", str(tmp_path / "report")]) == 0
    capsys.readouterr()
    final = (tmp_path / "report" / "tables" / "aggregate.csv").read_text()
    assert {line.split(",")[0] for line in final.splitlines()[1:]} == {"ppo", "ppo-narrow"}


def test_every_action_mode_is_a_whole_final_evaluation_recorded_apart(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``evaluation.modes``: the headline mode under ``final/`` and ``evaluation.csv`` as a
    study of one mode records it, each further mode under ``final_<mode>/`` and its own table;
    each is what the saved checkpoint gives in that mode, and the report reads them all."""
    study = tmp_path / "study.yaml"
    study.write_text(f"""\
name: e2e
output: {tmp_path / "out"}
seeds: 1
algorithms:
  - {{name: ppo, overrides: {PPO}}}
  - {{name: gppo, overrides: {GPPO_SMALL}}}
environments:
  - {{id: Pendulum-v1, steps: 256, num_envs: 2}}
perturbations: {{train: [nominal], evaluate: [nominal, gravity=0.5]}}
evaluation: {{episodes: 2, modes: [authors, mean]}}
executor: {{kind: local, workers: 2}}
""")
    assert main(["run", str(study)]) == 0
    client = MlflowClient(store_uri(tmp_path / "out"))
    for run in cell_runs(tmp_path):
        folder = Path(
            client.download_artifacts(run.info.run_id, "", str(tmp_path / run.info.run_id))
        )
        agent = load_checkpoint(folder / "checkpoint.pt").agent
        for mode, prefix, table in (
            ("authors", "final", "evaluation.csv"),
            ("mean", "final_mean", "evaluation_mean.csv"),
        ):
            logged = pd.read_csv(folder / table)
            for text in ("nominal", "gravity=0.5"):
                env = EnvSpec("Pendulum-v1", parse_perturbation(text), num_envs=2)
                again = evaluate(agent, env, 2, mode, seed=0 + EVAL_SEED_OFFSET)
                rows = logged[logged["perturbation"] == text]
                np.testing.assert_allclose(rows["return"], again.returns, rtol=1e-12)
                key = metric_key(prefix, text, "return_mean")
                assert run.data.metrics[key] == pytest.approx(again.mean, rel=1e-12)
        assert not {"final_authors", "evaluation_authors.csv"} & {
            a.path for a in client.list_artifacts(run.info.run_id)
        }
    authors = {tag_of(r, "algorithm"): r.data.metrics for r in cell_runs(tmp_path)}
    # GPPO's draws by the authors' sampler are not its mean actions.
    assert (
        authors["gppo"]["final/nominal/return_mean"]
        != authors["gppo"]["final_mean/nominal/return_mean"]
    )

    spec = load_study(study)
    frames = load_results(spec, expand(spec))
    assert frames.action_modes == ("authors", "mean")
    assert Counter(frames.modes["mode"]) == {"authors": 4, "mean": 4}
    headline = frames.modes[frames.modes["mode"] == "authors"].drop(columns="mode")
    pd.testing.assert_frame_equal(headline.reset_index(drop=True), frames.final)
    assert main(["report", str(study), "--quick", "--out", str(tmp_path / "report")]) == 0
    capsys.readouterr()
    text = (tmp_path / "report" / "report.md").read_text()
    assert "actions sampled as the GPPO authors' code samples" in text
