"""Exit codes of ``gppo-study`` that other tests do not cover: a training that diverges (1),
Ctrl-C during training (130), ``status`` of a bad study file and a second runner of a study
that is running (2, one line on stderr)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from processes import kill_group, start_cli, wait_until

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

#: A GPPO config whose learning rate makes the first update blow up (as in
#: tests/study/test_study_runner.py).
GPPO_DIVERGES = [
    "lr=1000000.0",
    "rollout_steps=64",
    "num_inducing=8",
    "num_sigma_points=2",
    "minibatch_size=64",
    "target_kl=null",
]
#: Deadlines for conditions another process must meet; three of them fit in the per-test limit.
WAIT_S = 90.0


def test_a_diverging_training_exits_1_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--algo", "gppo", "--env", "Pendulum-v1", "--steps", "512"]
    argv += ["--num-envs", "2", "--out", str(tmp_path / "run")]
    for override in GPPO_DIVERGES:
        argv += ["--set", override]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("gppo-study: training failed:"), err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("algo", "lrs", "steps"),
    [
        ("ppo", ["policy_lr=1e30", "value_lr=1e30"], 4096),
        ("ddpg", ["policy_lr=1e30", "q_lr=1e30"], 3000),
    ],
)
def test_any_algorithm_that_diverges_fails_instead_of_finishing_with_a_nan_policy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], algo: str, lrs: list[str], steps: int
) -> None:
    """A finite but absurd learning rate (each value passes the range checks) makes PPO's and
    DDPG's parameters NaN: the run stops at the report where that shows, exit 1, one line
    naming the parameter, and writes no results (it used to evaluate a NaN policy and finish)."""
    out = tmp_path / "run"
    argv = ["train", "--algo", algo, "--env", "Pendulum-v1", "--steps", str(steps)]
    argv += ["--out", str(out)]
    for override in lrs:
        argv += ["--set", override]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("gppo-study: training failed: training diverged by env step"), err
    assert "is not finite" in err
    assert not (out / "run.json").exists()


def test_ctrl_c_during_training_exits_130(tmp_path: Path) -> None:
    """SIGINT to a ``train`` that is under way (it has reported progress): exit code 130 and
    one line, not a traceback."""
    out = tmp_path / "run"
    argv = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "10000000"]
    argv += ["--num-envs", "2", "--set", "rollout_steps=64", "--out", str(out)]
    proc = start_cli(argv, tmp_path / "stderr", stdout=tmp_path / "stdout")
    try:
        # The header line comes before training; a progress line means training is under way.
        wait_until(
            lambda: len((tmp_path / "stdout").read_text().splitlines()) >= 2,
            "a progress line on stdout",
            proc,
            WAIT_S,
            tmp_path / "stderr",
        )
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends
        code = proc.wait(timeout=WAIT_S)
    finally:
        kill_group(proc)
    err = (tmp_path / "stderr").read_text()
    assert code == 130, err
    assert err.strip().splitlines() == ["gppo-study: interrupted"], err


STUDY = """\
name: locked
output: {out}
seeds: 1
algorithms:
  - {{name: ppo, overrides: {{rollout_steps: 64, hidden: [16, 16]}}}}
environments:
  - {{id: Pendulum-v1, steps: {steps}, num_envs: 2}}
evaluation: {{episodes: 1}}
executor: {{kind: local, workers: 1}}
"""


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ({"rollout_steps: 64": "rollout_step: 64"}, "rollout_step"),
        ({"seeds: 1": "seeds: [1"}, "study.yaml"),  # not YAML
        ({"Pendulum-v1": "Pendulm-v1"}, "Pendulm-v1"),
    ],
    ids=["unknown key", "malformed YAML", "unknown env"],
)
def test_status_of_a_bad_study_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: dict[str, str], needle: str
) -> None:
    text = STUDY.format(out=tmp_path / "out", steps=256)
    for old, new in edit.items():
        assert old in text
        text = text.replace(old, new)
    study = tmp_path / "study.yaml"
    study.write_text(text)
    assert main(["status", str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert needle in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_status_of_a_missing_study_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["status", str(tmp_path / "nothing.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "nothing.yaml" in err


def test_a_second_run_of_a_running_study_refuses_with_exit_2(tmp_path: Path) -> None:
    """While one ``gppo-study run`` holds the study, a second one says so in one line, exits 2
    and leaves the first running."""
    study = tmp_path / "study.yaml"
    study.write_text(STUDY.format(out=tmp_path / "out", steps=10_000_000))
    lock = tmp_path / "out" / ".runner.lock"
    proc = start_cli(["run", str(study)], tmp_path / "stderr", stdout=tmp_path / "stdout")
    try:
        # The runner writes its pid into the lock file once it holds the lock.
        wait_until(
            lambda: lock.exists() and lock.read_text().strip() == str(proc.pid),
            "the first runner taking the study's lock",
            proc,
            WAIT_S,
            tmp_path / "stderr",
        )
        # In a subprocess with a deadline: a second runner that did not refuse would train.
        try:
            second = subprocess.run(
                [sys.executable, "-m", "gppo.cli", "run", str(study)],
                capture_output=True,
                text=True,
                timeout=WAIT_S,
                check=False,
            )
        except subprocess.TimeoutExpired:
            raise AssertionError("the second runner did not refuse: it was still running") from None
        err = second.stderr.strip()
        assert second.returncode == 2, err
        assert len(err.splitlines()) == 1, err
        assert "another gppo-study runner holds this study" in err, err
        assert proc.poll() is None, "the first runner stopped"
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=WAIT_S) == 130
    finally:
        kill_group(proc)
