"""A local worker process that dies mid-study (SIGKILL, as the kernel's OOM killer would):
the runner records the run as FAILED, says why, exits 1 without a traceback, and the next
``gppo-study run`` runs what is left."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from study_helpers import role_of, study_runs

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

#: ``gppo-study`` whose workers kill themselves before the run of seed 1 starts. The patch
#: reaches the workers because each worker, forked from the fork server (or spawned where there
#: is none), imports the parent's main script (as ``__mp_main__``) before it unpickles the task.
CRASHING_RUNNER = """\
import os
import signal
import sys

from gppo.study import executors

real_execute_run = executors.execute_run


def execute_run(run, context, progress):
    if run.seed == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return real_execute_run(run, context, progress)


executors.execute_run = execute_run

if __name__ == "__main__":
    from gppo.cli import main

    sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.timeout(150)
def test_a_worker_that_dies_fails_its_run_and_the_runner_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = tmp_path / "study.yaml"
    study.write_text(f"""\
name: crash
output: {tmp_path / "out"}
seeds: 2
algorithms:
  - {{name: ppo, overrides: {{rollout_steps: 64, hidden: [16, 16]}}}}
environments:
  - {{id: Pendulum-v1, steps: 256, num_envs: 2}}
evaluation: {{episodes: 1}}
executor: {{kind: local, workers: 1}}
""")
    runner = tmp_path / "crashing_runner.py"
    runner.write_text(CRASHING_RUNNER)
    done = subprocess.run(
        [sys.executable, str(runner), "run", str(study)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert "Traceback" not in done.stderr, done.stderr
    assert "BrokenProcessPool" not in done.stderr, done.stderr
    assert done.returncode == 1, done.stdout + done.stderr
    assert "done: 1 finished, 1 failed" in done.stdout, done.stdout
    assert "FAILED: ppo/Pendulum-v1/nominal/seed=1: a worker process died" in done.stdout

    runs = study_runs(tmp_path / "out", "crash")
    (parent,) = [r for r in runs if role_of(r) == "study"]
    assert parent.info.status == "FAILED"
    cells = {r.info.run_name: r.info.status for r in runs if role_of(r) == "cell"}
    assert cells == {"ppo/Pendulum-v1/nominal/seed=0": "FINISHED"}  # seed 1 died before its run

    capsys.readouterr()
    assert main(["run", str(study)]) == 0  # a plain runner does what is left
    assert "1 finished, 0 failed, 1 already finished (skipped)" in capsys.readouterr().out
    runs = study_runs(tmp_path / "out", "crash")
    statuses = sorted(r.info.status for r in runs if role_of(r) == "cell")
    assert statuses == ["FINISHED", "FINISHED"]
