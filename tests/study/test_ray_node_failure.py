"""A node of a real Ray cluster dies mid-cell: Ray retries the task on another node and the retry
resumes the cell from its saved training state, in the same MLflow run.

The cluster is local but real: a head (``ray start --head``, no CPUs of its own, so no cell can
run there) and a worker node started as its own process (``ray start --address ...``) that alone
offers the custom resource the study's executor asks for, so the cell's task lands on it. Once
the cell has saved its first state (its marker file is on disk), the worker node is killed with
SIGKILL, every process of it; a new node with the same resource is started, Ray retries the lost
task there, and the study must end with one FINISHED run for its cell, the run the first attempt
created, which says it resumed at the saved env step, with every training episode logged once.
The study's output folder is on this machine's disk, which all three nodes share (on a real
cluster it must be a shared folder).

Services are started in sessions of their own and torn down by killing those sessions only
(see ``tests/study/test_study_services.py``, whose helpers this uses).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient
from processes import session_members, wait_until
from study_helpers import role_of, store_uri, study_runs
from test_study_services import (
    RAY_HEAD_PORTS,
    RAY_NODE_PORTS,
    STARTUP_S,
    kill_session,
    log_tail,
    ray_head_command,
    ray_start_command,
    ray_started,
    start_service,
    write_study,
)

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

#: The custom resource that only the worker nodes offer (one cell at a time each).
CELL_NODE = "cell_node"
#: Ports for each node's worker processes (one cell, and the workers that replace dead ones).
NODE_WORKER_PORTS = 8
#: Seconds the cell may take to save its first state, and the whole study to finish after the
#: node died (Ray's detection of the dead node, a new worker process importing torch and MLflow,
#: and the rest of the training); both well inside the test's timeout.
FIRST_STATE_S, FINISH_S = 180.0, 240.0
#: The cell's budget: its first state is saved at 1024 steps, so the node dies with most of it
#: still to train.
STEPS = 6144
#: The GCS declares a silent node dead after this many missed health checks of this period.
HEALTH_CHECK = {"RAY_health_check_period_ms": "1000", "RAY_health_check_failure_threshold": "5"}


@dataclass
class Cluster:
    """A local Ray cluster: its head's address, the environment its processes and drivers share
    (the auth token), its temp folder, and the sessions of its processes."""

    address: str
    env: Mapping[str, str]
    temp: Path
    sessions: list[subprocess.Popen[bytes]]

    def add_node(self, name: str) -> subprocess.Popen[bytes]:
        """Start a worker node (``ray start --address``) with one CPU and :data:`CELL_NODE`."""

        def command(ports: list[int], log: Path) -> list[str]:
            return ray_start_command(
                ports,
                self.temp,
                f"--address={self.address}",
                "--num-cpus=1",
                f"--resources={json.dumps({CELL_NODE: 1})}",
            )

        proc, _ = start_service(
            name,
            command,
            ray_started,
            ports=RAY_NODE_PORTS + NODE_WORKER_PORTS,
            cwd=self.temp,
            env=self.env,
            log_dir=self.temp,
        )
        self.sessions.append(proc)
        return proc


def kill_node(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL every process of a node's session at once (a machine that is gone says nothing
    first), then reap the ``ray start`` process."""
    for pid in session_members(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    proc.wait(30)


@pytest.fixture
def cluster() -> Iterator[Cluster]:
    """A head with no CPUs on free localhost ports, with a token of its own (see
    ``tests/study/test_study_services.py``'s ``ray_head``); every process torn down afterwards."""
    pytest.importorskip(
        "ray", reason="Ray is not installed here (the test dependency group brings ray[client])"
    )
    temp = Path(tempfile.mkdtemp(prefix="gppo-rnf-", dir="/tmp"))  # short: socket paths
    env = {
        **os.environ,
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
        "RAY_USAGE_STATS_ENABLED": "0",
        **HEALTH_CHECK,
    }

    def command(ports: list[int], log: Path) -> list[str]:
        return ray_head_command(ports, temp, num_cpus=0)

    head, ports = start_service(
        "ray head",
        command,
        ray_started,
        ports=RAY_HEAD_PORTS + NODE_WORKER_PORTS,
        cwd=temp,
        env=env,
        log_dir=temp,
    )
    state = Cluster(f"127.0.0.1:{ports[0]}", env, temp, [head])
    try:
        yield state
    finally:
        for proc in reversed(state.sessions):
            kill_session(proc)
        shutil.rmtree(temp, ignore_errors=True)


def _marker(states: Path) -> dict[str, object] | None:
    """The cell's state marker (``<hash>.json``), once it is on disk."""
    for path in states.glob("*.json"):
        with contextlib.suppress(OSError, ValueError):
            data: dict[str, object] = json.loads(path.read_text())
            return data
    return None


@pytest.mark.timeout(3 * STARTUP_S + FIRST_STATE_S + FINISH_S + 60)
def test_a_cell_whose_node_dies_is_retried_and_resumes_from_its_state(
    cluster: Cluster, tmp_path: Path
) -> None:
    first_node = cluster.add_node("ray node 1")
    study = write_study(
        tmp_path / "study.yaml",
        name="node-failure",
        output=str(tmp_path / "out"),
        seeds=1,
        algorithms=[{"name": "ppo", "overrides": {"rollout_steps": 64, "hidden": [16, 16]}}],
        environments=[{"id": "Hopper-v5", "steps": STEPS, "num_envs": 2}],
        perturbations={"train": ["nominal"], "evaluate": ["nominal"]},
        evaluation={"episodes": 2, "every": 2048, "periodic_episodes": 1},
        checkpoint={"every": 1024, "seconds": None},
        executor={"kind": "ray", "address": cluster.address, "resources": {CELL_NODE: 1}},
    )
    states = tmp_path / "out" / "states"
    log = tmp_path / "runner.log"
    with log.open("wb") as out:
        runner = subprocess.Popen(
            [sys.executable, "-m", "gppo.cli", "run", str(study)],
            cwd=tmp_path,
            env=dict(cluster.env),
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_until(
            lambda: _marker(states) is not None, "a first saved state", runner, FIRST_STATE_S, log
        )
        kill_node(first_node)
        marker = _marker(states)
        assert marker is not None
        saved_at = int(str(marker["env_steps"]))
        assert 0 < saved_at < STEPS, marker
        cluster.add_node("ray node 2")
        runner.wait(FINISH_S)
    except BaseException:
        kill_session(runner)
        raise
    printed = log.read_text(errors="replace")
    assert runner.returncode == 0, printed + "\n" + log_tail(cluster.temp / "ray node 1-1.log")
    assert "done: 1 finished, 0 failed" in printed, printed

    client = MlflowClient(store_uri(tmp_path / "out"))
    runs = study_runs(tmp_path / "out", "node-failure", deleted=True)
    cells = [r for r in runs if role_of(r) == "cell"]
    # One run for the cell, ever: the one the first attempt created, continued and FINISHED.
    assert [(r.info.run_id, r.info.status) for r in cells] == [(marker["run_id"], "FINISHED")]
    (cell,) = cells
    run_log = Path(client.download_artifacts(cell.info.run_id, "run.log", str(tmp_path)))
    resumed = [line for line in run_log.read_text().splitlines() if "resumes at env step" in line]
    assert len(resumed) == 1, run_log.read_text()
    assert int(resumed[0].rpartition(" ")[2]) >= saved_at, resumed  # not from zero
    assert cell.data.metrics["train/env_steps"] == STEPS
    # Every training episode once: as many points as episodes, none logged twice.
    returns = client.get_metric_history(cell.info.run_id, "train/episode_return")
    assert len(returns) == cell.data.metrics["train/total_episodes"]
    counts = client.get_metric_history(cell.info.run_id, "train/episodes")
    assert len({m.step for m in counts}) == len(counts)
    assert not list(states.glob("*.pt"))  # finished: its state is gone
