"""Progress when nobody watches a terminal (nohup, CI): ``run`` and ``tune`` with stdout in a
file print a plain line per run or trial start and end, and status lines at an interval.

Each test runs the real ``gppo-study`` in a subprocess with stdout redirected to a file (not a
TTY), on tiny budgets.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

STUDY = """\
name: progress
output: {output}
seeds: 2
algorithms: [{{name: ppo, overrides: {{rollout_steps: 64, minibatch_size: 64, hidden: [16, 16]}}}}]
environments: [{{id: InvertedPendulum-v5, steps: 2048, num_envs: 2}}]
perturbations: {{train: [nominal], evaluate: [nominal, gravity=0.5]}}
evaluation: {{episodes: 2}}
executor: {{kind: local, workers: 1}}
tuning:
  algorithm: ppo
  env: InvertedPendulum-v5
  steps: 2048
  seeds: 1
  trials: 2
  space: {{epochs: {{type: int, low: 2, high: 3}}}}
  pruner: {{kind: none}}
"""
NAMES = [f"ppo/InvertedPendulum-v5/nominal/seed={seed}" for seed in (0, 1)]
NUMBER = r"-?\d+(?:\.\d+)?(?:e[+-]\d+)?"
DURATION = r"(?:\d+d\d\dh|\d+h\d\dm|\d+m\d\ds|\d+s|unknown)"


def status_pattern(what: str) -> re.Pattern[str]:
    return re.compile(
        rf"status: \d+ finished, \d+ running, \d+ failed, \d+ remaining of 2 {what}; "
        rf"elapsed {DURATION}, ETA {DURATION}"
    )


def run_to_file(tmp_path: Path, *argv: str) -> list[str]:
    """``gppo-study <argv>`` with stdout into a file; its lines (exit code 0 asserted)."""
    study = tmp_path / "study.yaml"
    study.write_text(STUDY.format(output=tmp_path / "out"))
    stdout = tmp_path / "stdout.txt"
    with stdout.open("w") as out:
        proc = subprocess.run(
            [sys.executable, "-m", "gppo.cli", argv[0], str(study), *argv[1:]],
            stdout=out,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
            timeout=110,
        )
    lines = stdout.read_text().splitlines()
    assert proc.returncode == 0, "\n".join(lines) + proc.stderr
    return lines


def index(lines: list[str], pattern: str) -> int:
    """The one line that matches ``pattern`` in full."""
    found = [i for i, line in enumerate(lines) if re.fullmatch(pattern, line)]
    assert len(found) == 1, f"{len(found)} lines match {pattern!r}:\n" + "\n".join(lines)
    return found[0]


@pytest.mark.timeout(120)
def test_run_prints_plain_progress_when_stdout_is_a_file(tmp_path: Path) -> None:
    """A line per run start and end (state, final returns, wall time), status lines between."""
    lines = run_to_file(tmp_path, "run", "--status-interval", "0.5")
    ends = []
    for name in NAMES:
        start = index(lines, rf"started {re.escape(name)}")
        end = index(
            lines,
            rf"ended {re.escape(name)}: FINISHED in {DURATION}, "
            rf"final return nominal {NUMBER}, gravity=0\.5 {NUMBER}",
        )
        assert start < end
        ends.append(end)
    status = [i for i, line in enumerate(lines) if status_pattern("runs").fullmatch(line)]
    # Lines that come while the study runs, not a summary printed at its end.
    assert status, "\n".join(lines)
    assert status[0] < max(ends), "\n".join(lines)
    assert lines[-2] == "done: 2 finished, 0 failed, 0 already finished (skipped)"
    assert re.fullmatch(r"the study's parent run \w+ carries \d+ headline metrics .*", lines[-1])


@pytest.mark.timeout(120)
def test_tune_prints_status_lines_when_stdout_is_a_file(tmp_path: Path) -> None:
    """Trial start and end lines (state, objective, wall time), and status lines between."""
    lines = run_to_file(tmp_path, "tune", "--status-interval", "0.5")
    ends = []
    for number in (0, 1):
        start = index(lines, rf"trial {number} started: epochs=\d")
        end = index(lines, rf"trial {number} COMPLETE objective {NUMBER} in \d+s")
        assert start < end
        ends.append(end)
    status = [i for i, line in enumerate(lines) if status_pattern("trials").fullmatch(line)]
    assert status, "\n".join(lines)
    assert status[0] < max(ends), "\n".join(lines)


def test_the_status_interval_defaults_to_a_minute_and_must_be_positive(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from gppo.cli.parser import STATUS_INTERVAL_S, build_parser

    assert STATUS_INTERVAL_S == 60
    for command in ("run", "tune"):
        args = build_parser().parse_args([command, "study.yaml"])
        assert args.status_interval == STATUS_INTERVAL_S
        assert main([command, "study.yaml", "--status-interval", "0"]) == 2
        err = capsys.readouterr().err
        assert "--status-interval: must be a positive number of seconds" in err
