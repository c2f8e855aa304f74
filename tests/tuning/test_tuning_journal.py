"""Tuning on an Optuna journal file with 4 workers, end to end on real storages: the journal is
the default above 2 workers, the trial count is exact with none lost, and a ``kill -9`` of the
whole tuner is resumed with the killed trials failed by their stopped heartbeats and run again
(the checks ``tests/tuning/test_tuning.py`` makes of the sqlite storage)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import optuna
import pytest
from processes import kill_group, start_cli, wait_until
from study_helpers import study_runs, tag_of

from gppo.cli import main
from gppo.spec.study_spec import load_study
from gppo.tuning.job import tuning_job
from gppo.tuning.search import open_study

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

BASE = """\
name: tune
output: {out}
seeds: 1
algorithms:
  - {{name: ppo, overrides: {{hidden: [16, 16], rollout_steps: 64}}}}
environments:
  - {{id: Pendulum-v1, steps: 1024, num_envs: 2}}
evaluation: {{episodes: 2}}
tuning:
  algorithm: ppo
  env: Pendulum-v1
  steps: {steps}
  seeds: 1
  trials: {trials}
  space:
    policy_lr: {{type: float, low: 1.0e-4, high: 1.0e-2, log: true}}
    epochs: {{type: int, low: 2, high: 4}}
  sampler: {{kind: random, seed: 3}}
  pruner: {{kind: none}}
"""
WORKERS = 4


def write(tmp_path: Path, steps: int = 512, trials: int = 6) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(BASE.format(out=tmp_path / "out", steps=steps, trials=trials))
    return path


def trials_of(study: Path) -> list[optuna.trial.FrozenTrial]:
    return open_study(tuning_job(load_study(study), workers=WORKERS)).get_trials()


def test_the_default_storage_follows_the_workers_and_an_existing_search(tmp_path: Path) -> None:
    spec = load_study(write(tmp_path))
    out = (tmp_path / "out").resolve()
    assert tuning_job(spec, workers=2).storage == f"sqlite:///{out / 'optuna.db'}"
    assert tuning_job(spec, workers=3).storage == str(out / "optuna.journal")
    out.mkdir()
    (out / "optuna.db").touch()  # a search already there is resumed where it is
    assert tuning_job(spec, workers=8).storage == f"sqlite:///{out / 'optuna.db'}"


@pytest.mark.parametrize(
    ("make", "storage", "expected"),
    [
        (None, "elsewhere/search.db", "names a sqlite file: write sqlite:///"),
        ("folder", "a-folder", "is a folder, not an Optuna journal file"),
        ("sqlite", "search.journal", "is a sqlite database, not a journal"),
    ],
)
def test_a_bad_journal_path_is_one_line_before_anything_starts(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: str | None,
    storage: str,
    expected: str,
) -> None:
    study = write(tmp_path)
    path = tmp_path / storage
    if make == "folder":
        path.mkdir()
    elif make == "sqlite":
        path.write_bytes(b"SQLite format 3\x00" + bytes(100))
    assert main(["tune", str(study), "--storage", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(path) in err
    assert expected in err
    assert not (tmp_path / "out").exists()


@pytest.mark.timeout(240)
def test_four_workers_on_a_journal_keep_the_trial_count_and_lose_no_trial(
    tmp_path: Path,
) -> None:
    study = write(tmp_path, trials=6)
    assert main(["tune", str(study), "--workers", str(WORKERS)]) == 0
    out = tmp_path / "out"
    assert (out / "optuna.journal").is_file()
    assert not (out / "optuna.db").exists()
    trials = trials_of(study)
    assert [t.number for t in trials] == list(range(6))
    assert {t.state.name for t in trials} == {"COMPLETE"}
    assert all(t.value is not None for t in trials)
    runs = study_runs(tmp_path / "out", "tune", "trial")
    assert sorted(int(tag_of(r, "trial")) for r in runs) == list(range(6))
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert not list((out / "optuna.journal.heartbeats").glob("*"))  # finished: beats gone


#: Seconds the tuner has to finish 2 trials and start 4 more with 4 workers (on a 2-core
#: machine), and the test's limit, which then tunes two more:
#: generous on purpose.
RESUME_WAIT_S, RESUME_TIMEOUT_S = 180, 360


@pytest.mark.timeout(RESUME_TIMEOUT_S)
def test_four_workers_on_a_journal_resume_after_kill_9(tmp_path: Path) -> None:
    """``kill -9`` of the tuner and its 4 workers mid-trial leaves RUNNING trials in the
    journal; the rerun's stale-trial recovery fails them once their heartbeat files are older
    than the grace period (it waits up to grace + interval), keeps every finished trial, and
    runs exactly the trials still missing, each with one MLflow run."""
    study = write(tmp_path, steps=1024, trials=50)
    log = tmp_path / "tune.out"
    proc = start_cli(["tune", str(study), "--workers", str(WORKERS)], log)

    def all_workers_in_a_trial() -> bool:  # two trials done and all four workers in one
        text = log.read_text()
        return text.count("COMPLETE") >= 2 and text.count("started") >= 2 + WORKERS

    try:
        what = f"2 trials done and {WORKERS} more started"
        wait_until(all_workers_in_a_trial, what, proc, RESUME_WAIT_S, log)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        kill_group(proc)
    before = trials_of(study)
    finished = {t.number: t.params for t in before if t.state.name == "COMPLETE"}
    running = {t.number for t in before if t.state.name == "RUNNING"}
    assert len(finished) >= 2
    assert running, "the kill left no trial RUNNING"

    study.write_text(study.read_text().replace("trials: 50", f"trials: {len(finished) + 2}"))
    assert main(["tune", str(study), "--workers", str(WORKERS)]) == 0
    after = trials_of(study)
    assert {t.number: t.params for t in after if t.number in finished} == finished
    states = [t.state.name for t in after]
    assert "RUNNING" not in states
    assert states.count("COMPLETE") == len(finished) + 2  # exactly the missing ones were run
    assert {t.number for t in after if t.state.name == "FAIL"} == running
    runs = study_runs(tmp_path / "out", "tune", "trial")
    by_trial = {int(tag_of(r, "trial")): r for r in runs}
    assert len(by_trial) == len(runs)  # no trial recorded twice
    # Every trial that ran has its run; a killed one may have died between its creation in the
    # journal and its MLflow run's (4 workers: one may just have started).
    after_numbers = {t.number for t in after}
    assert after_numbers >= set(by_trial)
    assert set(by_trial) >= after_numbers - running
    for number in running & set(by_trial):
        assert by_trial[number].info.status == "FAILED"
        assert tag_of(by_trial[number], "trial_state") == "FAIL"
    for number in after_numbers - running:
        assert by_trial[number].info.status == "FINISHED"
