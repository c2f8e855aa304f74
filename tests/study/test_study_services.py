"""The study runner against real services: an MLflow tracking server, four local workers on one
sqlite store, and a local Ray head.

Nothing is mocked. Each service is started by a fixture in its own session (``setsid``) and torn
down by killing that session's processes only, so a Ray cluster or MLflow server that someone
else runs on the machine is left alone (``ray stop --force`` would kill every Ray process of the
user). Budgets are tiny (Pendulum-v1, a few hundred steps) so that each test takes seconds.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import pytest
import yaml
from mlflow.entities import Run
from mlflow.tracking import MlflowClient
from processes import session_members
from study_helpers import TINY_OVERRIDES, role_of, store_uri, tag_of

from gppo.algorithms import Budget, Progress
from gppo.algorithms.registry import train_config
from gppo.cli import main
from gppo.spec.plan import Plan, RunSpec, expand
from gppo.spec.study_spec import load_study
from gppo.study.workers import worker_context

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

#: Tiny hyperparameters: one run takes about a second.
PPO_TINY, DDPG_TINY = TINY_OVERRIDES["ppo"], TINY_OVERRIDES["ddpg"]
ARTIFACTS = {"config.json", "evaluation.csv", "checkpoint.pt", "run.log"}
#: The console scripts of this interpreter's environment (the venv's ``mlflow`` and ``ray``).
BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]
#: Seconds a service may take to answer after it is started (mlflow server: ~5-9 s here).
STARTUP_S = 45.0


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


#: Attempts at starting a service: a port picked free may be taken by another process before
#: the service binds it (the OS cannot hand a port to a child process that binds it itself).
START_ATTEMPTS = 3


def free_ports(count: int) -> list[int]:
    """``count`` distinct TCP ports that are free on 127.0.0.1 right now (the OS picks them,
    all bound at once so that none is picked twice). Another process may still take one
    before the service binds it: callers retry a start that fails on a taken port."""
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(socket.socket()) for _ in range(count)]
        for sock in socks:
            sock.bind(("127.0.0.1", 0))
        return [int(sock.getsockname()[1]) for sock in socks]


def port_taken(log: Path) -> bool:
    """Whether a service's log says it could not bind its port."""
    text = log.read_text(errors="replace").lower()
    return any(
        needle in text
        for needle in ("address already in use", "failed to bind", "port is already in use")
    )


def kill_session(leader: subprocess.Popen[bytes], grace_s: float = 3.0) -> None:
    """Stop ``leader`` (started with ``start_new_session=True``) and every process of its session.

    SIGTERM first, then SIGKILL for whatever is left after ``grace_s``. A session, not a process
    group: Ray's workers run in process groups of their own, but stay in the session.
    """
    sid = leader.pid
    if leader.poll() is None:
        os.killpg(sid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            leader.wait(grace_s)
    for pid in session_members(sid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    if leader.poll() is None:
        leader.wait(10)


def log_tail(path: Path, lines: int = 40) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


def write_study(path: Path, **sections: Any) -> Path:
    """Write a study file from ``sections`` (YAML data, as a researcher would write it)."""
    path.write_text(yaml.safe_dump(sections, sort_keys=False))
    return path


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``gppo-study`` in-process: the exit code and everything it printed."""
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out + captured.err


def git_head() -> str:
    """The checkout's commit, or ``unknown`` outside a git checkout (as the runner tags it)."""
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def parent_and_cells(client: MlflowClient, name: str) -> tuple[Run, dict[str, list[Run]]]:
    """The study's one parent run, and its child runs grouped by config hash."""
    experiment = client.get_experiment_by_name(name)
    assert experiment is not None, f"no MLflow experiment named {name!r}"
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    parents = [r for r in runs if role_of(r) == "study"]
    assert len(parents) == 1, f"expected one parent run, found {len(parents)}"
    cells: dict[str, list[Run]] = {}
    for run in runs:
        if role_of(run) == "cell":
            cells.setdefault(tag_of(run, "config_hash"), []).append(run)
    return parents[0], cells


def one_finished_run_per_cell(plan: Plan, cells: Mapping[str, list[Run]]) -> dict[str, Run]:
    """Check that every grid cell has exactly one run, FINISHED; return them by run name."""
    assert set(cells) == set(plan.hashes), "the store's cells are not the plan's"
    out = {}
    for spec in plan.runs:
        runs = cells[spec.config_hash]
        assert [r.info.status for r in runs] == ["FINISHED"], f"{spec.name}: {runs}"
        out[spec.name] = runs[0]
    return out


def history(client: MlflowClient, run: Run, key: str) -> list[tuple[int, float]]:
    """``(step, value)`` of every point of a metric, in step order."""
    points = client.get_metric_history(run.info.run_id, key)
    return sorted((m.step, m.value) for m in points)


def artifact_text(client: MlflowClient, run: Run, path: str, into: Path) -> str:
    """The text of one of ``run``'s artifacts, downloaded into the folder ``into``."""
    into.mkdir(parents=True, exist_ok=True)
    return Path(client.download_artifacts(run.info.run_id, path, str(into))).read_text()


def check_cell_identity(run: Run, spec: RunSpec, parent: Run) -> None:
    """A child run's name, parent, identifying tags and params are those of its grid cell."""
    tags, params = run.data.tags, run.data.params
    assert run.info.run_name == spec.name
    assert tags["mlflow.parentRunId"] == parent.info.run_id
    assert tags["gppo.algorithm"] == spec.algorithm
    assert tags["gppo.env"] == spec.env_id
    assert tags["gppo.perturbation"] == spec.perturbation
    assert tags["gppo.seed"] == str(spec.seed)
    assert tags["gppo.git_commit"] == git_head()
    assert tags["gppo.git_dirty"] in ("True", "False", "unknown")
    assert tags["gppo.config_hash"] == spec.config_hash
    assert tags["gppo.version.mlflow"] == mlflow.__version__
    assert params["seed"] == str(spec.seed)
    assert params["env.id"] == spec.env_id
    assert params["budget.amount"] == str(spec.budget_amount)
    assert params["budget.unit"] == spec.budget_unit
    assert {f"config.{field}" for field in spec.config_fields()} <= set(params), (
        "config not flattened"
    )
    overrides = PPO_TINY if spec.algorithm == "ppo" else DDPG_TINY
    for key in ("batch_size", "rollout_steps", "start_steps"):
        if key in overrides:
            assert params[f"config.{key}"] == str(overrides[key])


# ---------------------------------------------------------------------------------------------
# 1. A real MLflow tracking server
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MlflowServer:
    url: str
    artifacts: Path


def start_service(
    name: str,
    command: Callable[[list[int], Path], list[str]],
    ready: Callable[[list[int], Path], bool],
    *,
    ports: int,
    cwd: Path,
    env: Mapping[str, str],
    log_dir: Path,
) -> tuple[subprocess.Popen[bytes], list[int]]:
    """Start ``command(ports, log)`` in a session of its own, output to ``log``, and wait until
    ``ready(ports, log)``; return the process and its ports.

    ``ports`` free ports are picked for each attempt. A start that ends because one of them was
    taken meanwhile is retried on new ones (:data:`START_ATTEMPTS` in all); any other early
    end, or no readiness within :data:`STARTUP_S`, fails the test with the service's log.
    """
    for attempt in range(1, START_ATTEMPTS + 1):
        picked = free_ports(ports)
        log = log_dir / f"{name}-{attempt}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                command(picked, log),
                cwd=cwd,
                env=dict(env),
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            deadline = time.monotonic() + STARTUP_S
            while not ready(picked, log):
                if proc.poll() is not None:
                    break
                if time.monotonic() > deadline:
                    pytest.fail(f"{name} not up after {STARTUP_S:.0f}s:\n{log_tail(log)}")
                time.sleep(0.25)
            else:
                return proc, picked
        except BaseException:
            kill_session(proc)
            raise
        kill_session(proc)
        if not port_taken(log):
            pytest.fail(f"{name} exited with {proc.returncode}:\n{log_tail(log)}")
    pytest.fail(f"{name}: its ports were taken {START_ATTEMPTS} times in a row:\n{log_tail(log)}")


@pytest.fixture
def mlflow_server(tmp_path: Path) -> Iterator[MlflowServer]:
    """``mlflow server`` on a free localhost port, with a sqlite backend and proxied artifacts
    (clients upload over HTTP, as they would to a remote server), in ``tmp_path/server``."""
    root = tmp_path / "server"
    root.mkdir()
    artifacts = root / "artifacts"
    # The job runner (huey consumers for MLflow's server-side jobs) is not needed and costs a
    # few seconds of start-up and eight more processes on a 2-core machine.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}

    def command(ports: list[int], log: Path) -> list[str]:
        return [
            str(BIN / "mlflow"),
            "server",
            "--backend-store-uri",
            f"sqlite:///{root / 'server.db'}",
            "--serve-artifacts",
            "--artifacts-destination",
            str(artifacts),
            "--host",
            "127.0.0.1",
            "--port",
            str(ports[0]),
            "--workers",
            "1",
        ]

    def healthy(ports: list[int], log: Path) -> bool:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{ports[0]}/health", timeout=2) as r:
                return bool(r.status == 200)
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            return False

    proc, (port,) = start_service(
        "mlflow server", command, healthy, ports=1, cwd=root, env=env, log_dir=root
    )
    try:
        yield MlflowServer(f"http://127.0.0.1:{port}", artifacts)
    finally:
        kill_session(proc)


def test_a_study_tracked_by_an_mlflow_server(
    mlflow_server: MlflowServer,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every cell ends as one FINISHED child run on the server, with its tags, params, curves,
    final metrics and artifacts; the artifacts went through the server to its storage."""
    monkeypatch.chdir(tmp_path)  # nothing may land in the working directory either
    study = write_study(
        tmp_path / "study.yaml",
        name="served",
        tracking=mlflow_server.url,
        output=str(tmp_path / "out"),
        seeds=[3],
        algorithms=[
            {"name": "ppo", "overrides": PPO_TINY},
            {"name": "ddpg", "overrides": DDPG_TINY},
        ],
        environments=[{"id": "Pendulum-v1", "steps": 512, "num_envs": 2}],
        perturbations={"train": ["nominal"], "evaluate": ["nominal", "gravity=0.5"]},
        evaluation={"episodes": 2},
        executor={"kind": "local", "workers": 2},
    )
    code, printed = run_cli(["run", str(study)], capsys)
    assert code == 0, printed

    plan = expand(load_study(study))
    client = MlflowClient(mlflow_server.url)
    parent, cells = parent_and_cells(client, "served")
    assert parent.info.status == "FINISHED"
    assert tag_of(parent, "git_commit") == git_head()
    runs = one_finished_run_per_cell(plan, cells)
    for spec in plan.runs:
        run = runs[spec.name]
        check_cell_identity(run, spec, parent)
        returns = history(client, run, "train/episode_return")
        assert returns, f"{spec.name}: no training curve"
        # 512 steps on 2 envs: one 200-step episode on each.
        assert run.data.metrics["train/total_episodes"] == 2
        for variant in ("nominal", "gravity:0.5"):
            assert -2000 < run.data.metrics[f"final/{variant}/return_mean"] <= 0
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert artifacts >= ARTIFACTS, f"{spec.name}: artifacts {sorted(artifacts)}"
        downloads = tmp_path / "downloads" / run.info.run_id
        config = json.loads(artifact_text(client, run, "config.json", downloads))
        assert config == json.loads(json.dumps(spec.to_dict()))
        csv_rows = artifact_text(client, run, "evaluation.csv", downloads).splitlines()
        assert len(csv_rows) == 1 + 2 * 2  # header, 2 episodes x 2 variants
    # Proxied: the files are in the server's storage, not in the client's working directory.
    assert len(list(mlflow_server.artifacts.rglob("checkpoint.pt"))) == len(plan.runs)
    assert not (tmp_path / "mlruns").exists()


# ---------------------------------------------------------------------------------------------
# 2. Four local workers on one sqlite store
# ---------------------------------------------------------------------------------------------

#: Runs ``gppo-study`` with every run's MetricBuffer flushing after 3 metrics instead of 900, so
#: that four workers hit the one sqlite file with dozens of small writes at once, not one each.
#: The patch reaches the workers because each worker, forked from the fork server (or spawned
#: where there is none), imports the parent's main script (as ``__mp_main__``) before it
#: unpickles the task. Each
#: flush appends a line to FLUSH_LOG, so the test can tell the patch took effect.
#:
#: The runs write at the same time by construction, not by luck of the scheduler: each run's
#: buffer is made once its MLflow run exists, and waits there (a barrier of files in BARRIER)
#: until every run of the study has got that far. With 4 workers and 4 runs no worker can take
#: a second run first, so all 4 runs are RUNNING at once and each is written by its own worker.
CONTENTION_RUNNER = """\
import os
import sys
import time

from gppo.study import cell
from gppo.tracking import metric_buffer

FLUSH_LOG = os.environ["GPPO_TEST_FLUSH_LOG"]
BARRIER = os.environ["GPPO_TEST_BARRIER"]
RUNS = int(os.environ["GPPO_TEST_BARRIER_RUNS"])
BARRIER_S = 150.0


class SmallBatches(metric_buffer.MetricBuffer):
    def __init__(self, store, run_id, **options):
        super().__init__(store, run_id, max_items=3, max_seconds=3600.0, **options)
        open(os.path.join(BARRIER, run_id), "w").close()
        deadline = time.monotonic() + BARRIER_S
        while len(os.listdir(BARRIER)) < RUNS:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"only {len(os.listdir(BARRIER))} of {RUNS} runs started within "
                    f"{BARRIER_S:.0f} s: the workers did not run at once"
                )
            time.sleep(0.05)

    def flush(self):
        count = len(self.pending)
        super().flush()
        if count:
            with open(FLUSH_LOG, "a") as log:
                log.write(f"{os.getpid()} {count}\\n")


cell.MetricBuffer = SmallBatches

if __name__ == "__main__":
    from gppo.cli import main

    sys.exit(main(sys.argv[1:]))
"""


#: The limit of the tests that use the four-worker study (it is built in the first of them):
#: its 4 trainings at once, then 4 more in the test itself, on a 2-core machine that may be
#: busy with other work.
FOUR_WORKERS_TIMEOUT_S = 300


@dataclass(frozen=True)
class FourWorkerStudy:
    plan: Plan
    client: MlflowClient
    parent: Run
    runs: dict[str, Run]
    output: Path
    flushes: list[tuple[int, int]]  # (worker pid, metrics in the batch)


@pytest.fixture(scope="module")
def four_worker_study(tmp_path_factory: pytest.TempPathFactory) -> FourWorkerStudy:
    """A 4-cell study (PPO and DDPG x 2 seeds, periodic evaluation on) run by 4 local workers
    into the study's default sqlite store, by the real ``gppo-study`` in a subprocess."""
    root = tmp_path_factory.mktemp("four_workers")
    study = write_study(
        root / "study.yaml",
        name="contended",
        output=str(root / "out"),
        seeds=2,
        algorithms=[
            {"name": "ppo", "overrides": PPO_TINY},
            {"name": "ddpg", "overrides": DDPG_TINY},
        ],
        # 512 steps on each of 2 envs: 4 episodes, 8 PPO updates, ~11 DDPG reports.
        environments=[{"id": "Pendulum-v1", "steps": 1024, "num_envs": 2}],
        perturbations={"train": ["nominal"], "evaluate": ["nominal", "gravity=0.5"]},
        evaluation={"episodes": 2, "every": 256, "periodic_episodes": 1},
        executor={"kind": "local", "workers": 4},
    )
    runner = root / "contention_runner.py"
    runner.write_text(CONTENTION_RUNNER)
    flush_log = root / "flushes.txt"
    barrier = root / "barrier"
    barrier.mkdir()
    env = {
        **os.environ,
        "GPPO_TEST_FLUSH_LOG": str(flush_log),
        "GPPO_TEST_BARRIER": str(barrier),
        "GPPO_TEST_BARRIER_RUNS": "4",
    }
    done = subprocess.run(
        [sys.executable, str(runner), "run", str(study)],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        # 4 workers training at once on however many cores there are; well inside
        # FOUR_WORKERS_TIMEOUT_S, so that its output shows when it runs over.
        timeout=FOUR_WORKERS_TIMEOUT_S - 90,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    plan = expand(load_study(study))
    client = MlflowClient(store_uri(root / "out"))
    parent, cells = parent_and_cells(client, "contended")
    runs = one_finished_run_per_cell(plan, cells)
    flushes = [
        (int(pid), int(n))
        for pid, n in (line.split() for line in flush_log.read_text().split("\n") if line)
    ]
    return FourWorkerStudy(plan, client, parent, runs, root / "out", flushes)


def direct_reports(spec: RunSpec) -> tuple[list[Progress], int]:
    """The engine's own reports for ``spec`` (called directly, no tracking), and its episodes.

    Report times and episode counts depend on the budget and episode lengths only (Pendulum's
    episodes always last 200 steps), not on the random numbers.
    """
    reports: list[Progress] = []
    result = train_config(
        spec.algorithm,
        spec.config,
        spec.env_spec(),
        spec.seed,
        Budget(spec.budget_amount, spec.budget_unit),
        reports.append,
    )
    return reports, result.episodes


@pytest.mark.timeout(FOUR_WORKERS_TIMEOUT_S)
def test_four_workers_on_one_sqlite_store_lose_no_metric(
    four_worker_study: FourWorkerStudy,
) -> None:
    """Every episode, every progress report and every periodic evaluation is in the store."""
    study = four_worker_study
    assert study.parent.info.status == "FINISHED"
    # The contention was real: the 4 runs were RUNNING at once (the runner's barrier) and each
    # worker wrote its run in many small batches.
    per_worker = Counter(pid for pid, _ in study.flushes)
    assert len(per_worker) == 4, f"flushes by worker process: {per_worker}"
    assert min(per_worker.values()) >= 10, f"flushes by worker process: {per_worker}"
    assert max_concurrent(study.runs.values()) == 4
    for spec in study.plan.runs:
        run = study.runs[spec.name]
        check_cell_identity(run, spec, study.parent)
        reports, episodes = direct_reports(spec)
        assert run.data.metrics["train/total_episodes"] == episodes
        returns = history(study.client, run, "train/episode_return")
        assert len(returns) == episodes, f"{spec.name}: {len(returns)} of {episodes} returns"
        assert sorted(step for step, _ in returns) == sorted(
            step for report in reports for step in report.episode_steps
        )
        counts = history(study.client, run, "train/episodes")
        steps = [step for step, _ in counts]
        assert steps == [report.env_steps for report in reports], spec.name
        assert all(a < b for a, b in itertools.pairwise(steps)), spec.name
        assert [value for _, value in counts] == [report.episodes for report in reports]
        expected_evals = periodic_evaluation_steps(reports, every=256)
        assert len(expected_evals) >= 2, spec.name
        for variant in ("nominal", "gravity:0.5"):
            evals = history(study.client, run, f"eval/{variant}/return_mean")
            assert [step for step, _ in evals] == expected_evals, f"{spec.name} {variant}"


def max_concurrent(runs: Iterable[Run]) -> int:
    """The most runs that were RUNNING at once, from their MLflow start and end times."""
    edges = sorted(
        edge for r in runs for edge in ((r.info.start_time, 1), (r.info.end_time or 0, -1))
    )
    level = peak = 0
    for _, change in edges:  # an end sorts before a start at the same millisecond
        level += change
        peak = max(peak, level)
    return peak


def periodic_evaluation_steps(reports: list[Progress], every: int) -> list[int]:
    """The report steps at which a periodic evaluation is due: the first report at or after
    ``every`` steps, then the first at least ``every`` steps after the previous evaluation."""
    due, steps = every, []
    for report in reports:
        if report.env_steps >= due:
            steps.append(report.env_steps)
            due = report.env_steps + every
    return steps


def test_episodes_that_end_together_are_all_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each finished episode is one point of ``train/episode_length``, even when the parallel
    envs finish theirs at the same env step with the same length (Pendulum-v1's episodes all
    last 200 steps, so PPO's 2 envs end theirs together)."""
    monkeypatch.chdir(tmp_path)
    study = write_study(
        tmp_path / "study.yaml",
        name="together",
        output=str(tmp_path / "out"),
        seeds=[0],
        algorithms=[{"name": "ppo", "overrides": PPO_TINY}],
        environments=[{"id": "Pendulum-v1", "steps": 1024, "num_envs": 2}],
        evaluation={"episodes": 1},
        executor={"kind": "local", "workers": 1},
    )
    code, printed = run_cli(["run", str(study)], capsys)
    assert code == 0, printed
    client = MlflowClient(store_uri(tmp_path / "out"))
    _, cells = parent_and_cells(client, "together")
    (run,) = (runs[0] for runs in cells.values())
    episodes = int(run.data.metrics["train/total_episodes"])
    assert episodes == 4
    assert len(history(client, run, "train/episode_return")) == episodes
    lengths = history(client, run, "train/episode_length")
    assert len(lengths) == episodes, f"{len(lengths)} of {episodes} episode lengths: {lengths}"


def _open_store_when_released(uri: str, barrier: Any, results: Any) -> None:
    from gppo.tracking.store import Store

    barrier.wait()
    try:
        Store(uri).experiment("race")
        results.put("ok")
    except Exception as err:  # reported to the test, which names it
        results.put(f"{type(err).__name__}: {err}")


def test_processes_opening_a_new_sqlite_store_together_all_succeed(tmp_path: Path) -> None:
    """The runner, its workers and a status command may open a fresh store at the same time:
    the schema is created once and every opener gets the same experiment."""
    # The workers' own start method: forked from the fork server, which has imported the
    # store's modules, so the four open the store within moments of each other.
    ctx = worker_context()
    barrier, results = ctx.Barrier(4), ctx.Queue()
    uri = f"sqlite:///{tmp_path / 'fresh' / 'mlflow.db'}"
    procs = [
        ctx.Process(target=_open_store_when_released, args=(uri, barrier, results))
        for _ in range(4)
    ]
    for p in procs:
        p.start()
    outcomes = [results.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=10)
    assert outcomes == ["ok"] * 4
    assert len(MlflowClient(uri).search_experiments(filter_string="name = 'race'")) == 1


@pytest.mark.timeout(FOUR_WORKERS_TIMEOUT_S)  # it may be the test that builds the study
def test_a_sqlite_study_keeps_its_artifacts_in_its_output_folder(
    four_worker_study: FourWorkerStudy,
) -> None:
    """With the default store (sqlite in the study's folder), the study is self-contained: the
    artifacts lie in the output folder too, not in the runner's working directory."""
    study = four_worker_study
    output = study.output.resolve()
    for name, run in study.runs.items():
        location = Path(run.info.artifact_uri.removeprefix("file://"))
        assert location.is_relative_to(output), f"{name}: artifacts in {location}"


# ---------------------------------------------------------------------------------------------
# 3. The Ray executor on a real local Ray head
# ---------------------------------------------------------------------------------------------


#: Ports for the Ray head's worker processes (and this driver): one per process alive at once,
#: with room for the workers that replace those the crash tests kill.
RAY_WORKER_PORTS = 24


#: Ports a Ray node opens besides its workers' (:func:`ray_start_command`), and a head's more.
RAY_NODE_PORTS, RAY_HEAD_PORTS = 6, 8


def ray_start_command(ports: list[int], temp: Path, *options: str) -> list[str]:
    """``ray start --block`` for a node of a local test cluster, ``options`` added: on
    127.0.0.1, in the temp folder ``temp``, with every port it opens named (the first
    :data:`RAY_NODE_PORTS` its own, the rest for its worker processes)."""
    node, objects, agent_grpc, agent_http, metrics, runtime_env = ports[:RAY_NODE_PORTS]
    return [
        sys.executable,
        "-m",
        "ray.scripts.scripts",
        "start",
        *options,
        "--block",
        "--node-ip-address=127.0.0.1",
        f"--node-manager-port={node}",
        f"--object-manager-port={objects}",
        f"--dashboard-agent-grpc-port={agent_grpc}",
        f"--dashboard-agent-listen-port={agent_http}",
        f"--metrics-export-port={metrics}",
        f"--runtime-env-agent-port={runtime_env}",
        f"--worker-port-list={','.join(map(str, ports[RAY_NODE_PORTS:]))}",
        "--disable-usage-stats",
        f"--temp-dir={temp}",
    ]


def ray_head_command(ports: list[int], temp: Path, num_cpus: int) -> list[str]:
    """``ray start --head`` (:func:`ray_start_command`) with ``num_cpus`` CPUs and no dashboard:
    ``ports[0]`` is the GCS (the cluster's address), ``ports[1]`` the client server's."""
    gcs, client = ports[: RAY_HEAD_PORTS - RAY_NODE_PORTS]
    return ray_start_command(
        ports[RAY_HEAD_PORTS - RAY_NODE_PORTS :],
        temp,
        "--head",
        f"--port={gcs}",
        f"--ray-client-server-port={client}",
        f"--num-cpus={num_cpus}",
        "--include-dashboard=false",
    )


def ray_started(ports: list[int], log: Path) -> bool:
    """Whether a ``ray start`` log says the node is up."""
    return "Ray runtime started" in log.read_text(errors="replace")


@dataclass(frozen=True)
class RayHead:
    address: str
    num_cpus: int


#: The token of every head this test process starts. Ray reads a driver's token once per
#: process: a head started anew (the fixture is torn down between modules, and a process that
#: runs tests of other modules in between starts a second one) must take the token this
#: process already holds, or the driver's next connection is refused.
RAY_TOKEN = secrets.token_hex(32)


@pytest.fixture(scope="module")
def ray_head() -> Iterator[RayHead]:
    """``ray start --head --block`` on free localhost ports with 2 CPUs, torn down afterwards.

    Ray 2.61 starts clusters with token authentication on: a head refuses to start without a
    token (``ray get-auth-token --generate`` would write one to ``~/.ray``). The fixture makes
    a token (:data:`RAY_TOKEN`) and hands it to the head (and so to its workers) and to this
    process, the driver, through ``RAY_AUTH_TOKEN``; nothing outside the test is touched.
    """
    pytest.importorskip(
        "ray", reason="Ray is not installed here (the test dependency group brings ray[client])"
    )
    # Unix socket paths (<temp>/session_<date>_<pid>/sockets/plasma_store) must stay under
    # 108 bytes, so the temp dir is a short one in /tmp rather than pytest's tmp_path.
    temp = Path(tempfile.mkdtemp(prefix="gppo-ray-", dir="/tmp"))
    token = RAY_TOKEN
    env = {**os.environ, "RAY_AUTH_TOKEN": token, "RAY_USAGE_STATS_ENABLED": "0"}
    num_cpus = 2

    def command(ports: list[int], log: Path) -> list[str]:
        # Every port the head opens is named: Ray's defaults (6379, 10001, 8265, ...) collide
        # with any other Ray or service on the machine, and a random one it picks itself may
        # be one that another test of this run picked too. Workers take ports from the list.
        return ray_head_command(ports, temp, num_cpus)

    proc, ports = start_service(
        "ray start",
        command,
        ray_started,
        ports=RAY_HEAD_PORTS + RAY_WORKER_PORTS,
        cwd=temp,
        env=env,
        log_dir=temp,
    )
    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("RAY_AUTH_TOKEN", token)
            patch.setenv("RAY_USAGE_STATS_ENABLED", "0")
            yield RayHead(f"127.0.0.1:{ports[0]}", num_cpus)
    finally:
        import ray

        ray.shutdown()  # the runner connected this process to the head as a driver
        kill_session(proc)
        shutil.rmtree(temp, ignore_errors=True)


def ray_study(root: Path, name: str, executor: dict[str, Any]) -> Path:
    """A two-run PPO study (seeds 0, 1) for the Ray executor; its sqlite store is in ``root``."""
    return write_study(
        root / "study.yaml",
        name=name,
        output=str(root / "out"),
        seeds=2,
        algorithms=[{"name": "ppo", "overrides": PPO_TINY}],
        environments=[{"id": "Pendulum-v1", "steps": 1024, "num_envs": 2}],
        perturbations={"train": ["nominal"], "evaluate": ["nominal", "gravity=0.5"]},
        evaluation={"episodes": 2, "every": 512, "periodic_episodes": 1},
        executor=executor,
    )


def test_a_study_on_a_ray_cluster(
    ray_head: RayHead,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Both runs execute as Ray tasks on the cluster and end FINISHED in the sqlite store."""
    monkeypatch.chdir(tmp_path)
    study = ray_study(tmp_path, "on-ray", {"kind": "ray", "address": ray_head.address})
    code, printed = run_cli(["run", str(study)], capsys)
    assert code == 0, printed

    plan = expand(load_study(study))
    client = MlflowClient(store_uri(tmp_path / "out"))
    parent, cells = parent_and_cells(client, "on-ray")
    assert parent.info.status == "FINISHED"
    runs = one_finished_run_per_cell(plan, cells)
    assert len(runs) == 2
    for spec in plan.runs:
        run = runs[spec.name]
        check_cell_identity(run, spec, parent)
        assert len(history(client, run, "train/episode_return")) == 4
        assert "final/gravity:0.5/return_mean" in run.data.metrics
        assert {a.path for a in client.list_artifacts(run.info.run_id)} >= ARTIFACTS
    # The runner drove this very cluster (Ray may spell the head's host as its node IP).
    import ray

    assert ray.is_initialized()
    gcs = ray.get_runtime_context().gcs_address
    assert gcs.rpartition(":")[2] == ray_head.address.rpartition(":")[2], gcs
    assert ray.cluster_resources().get("CPU") == ray_head.num_cpus


def test_ray_executor_requests_the_resources_the_study_asks_for(
    ray_head: RayHead,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``executor.resources: {num_cpus: 2}`` on a 2-CPU cluster: one run at a time, so the two
    runs' MLflow lifetimes do not overlap (with the default of one CPU each they would)."""
    monkeypatch.chdir(tmp_path)
    study = ray_study(
        tmp_path,
        "ray-resources",
        {"kind": "ray", "address": ray_head.address, "resources": {"num_cpus": ray_head.num_cpus}},
    )
    code, printed = run_cli(["run", str(study)], capsys)
    assert code == 0, printed
    client = MlflowClient(store_uri(tmp_path / "out"))
    _, cells = parent_and_cells(client, "ray-resources")
    spans = sorted((r.info.start_time, r.info.end_time) for runs in cells.values() for r in runs)
    assert len(spans) == 2
    assert None not in spans[0]
    (_, first_end), (second_start, _) = spans
    overlap_s = (first_end - second_start) / 1000
    assert overlap_s <= 0, (
        f"the runs overlapped by {overlap_s:.1f}s, though each asked for all CPUs"
    )


def test_a_task_no_node_can_place_is_refused_in_bounded_time_before_any_run(
    ray_head: RayHead,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``executor.resources`` no node offers (64 CPUs of a 2-CPU head; a custom resource it
    lacks): one line naming what is asked and what the nodes offer, exit 2, once the wait for
    a node to join is over (shortened here), and no MLflow run created. Ray itself would keep
    the tasks queued for ever, without a word."""
    from gppo.study import executors

    monkeypatch.setattr(executors, "PLACE_WAIT_S", 2.0)
    monkeypatch.chdir(tmp_path)
    for name, resources, said in [
        ("ray-cpus", {"num_cpus": 64}, "it asks for CPU 64; the most any node offers is 2"),
        ("ray-custom", {"tpu_slice": 1}, "it asks for tpu_slice 1; the most any node offers is 0"),
    ]:
        executor = {"kind": "ray", "address": ray_head.address, "resources": resources}
        (tmp_path / name).mkdir()
        study = ray_study(tmp_path / name, name, executor)
        code = main(["run", str(study)])
        err = capsys.readouterr().err
        # In this process MLflow's INFO lines show too (the console script quiets them first).
        lines = [line for line in err.splitlines() if "INFO mlflow" not in line]
        assert code == 2, err
        assert len(lines) == 1, err
        assert "Traceback" not in err
        assert "executor.resources: no node of the Ray cluster" in lines[0]
        assert said in lines[0]
        client = MlflowClient(store_uri(tmp_path / name / "out"))
        experiment = client.get_experiment_by_name(name)
        runs = [] if experiment is None else client.search_runs([experiment.experiment_id])
        assert runs == []


def _ray_study_with_a_broken_task(
    tmp_path: Path, name: str, ray_head: RayHead, monkeypatch: pytest.MonkeyPatch, how: str
) -> Path:
    """A two-run Ray study whose task for seed 1 raises (``how="raise"``) or kills its own Ray
    worker process (``how="die"``) before the run starts; seed 0's task is the real one.

    The task the executor sends is wrapped here, in the driver: Ray pickles the nested
    function by value, so it reaches the cluster's workers as it is, around the real
    ``execute_run``.
    """
    from gppo.study import executors

    real = executors.execute_run

    def task(run: RunSpec, context: Any, progress: Any = None) -> Any:
        if run.seed == 1:
            if how == "die":
                os.kill(os.getpid(), signal.SIGKILL)
            raise RuntimeError("the task broke before its run")
        return real(run, context, progress)

    monkeypatch.setattr(executors, "execute_run", task)
    monkeypatch.chdir(tmp_path)
    return ray_study(tmp_path, name, {"kind": "ray", "address": ray_head.address})


@pytest.mark.timeout(180)
@pytest.mark.parametrize(
    ("how", "error"),
    [
        ("raise", "RuntimeError: the task broke before its run"),
        ("die", "WorkerCrashedError"),
    ],
)
def test_a_ray_task_that_raises_or_whose_worker_dies_fails_its_run_only(
    ray_head: RayHead,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    how: str,
    error: str,
) -> None:
    """The broken task's run is reported FAILED with the reason; the other run finishes; the
    runner exits 1 with its summary, no traceback, and the study run ends FAILED."""
    name = f"ray-{how}"
    study = _ray_study_with_a_broken_task(tmp_path, name, ray_head, monkeypatch, how)
    code, printed = run_cli(["run", str(study)], capsys)
    assert code == 1, printed
    assert "Traceback" not in printed
    assert "done: 1 finished, 1 failed" in printed, printed
    (line,) = [x for x in printed.splitlines() if x.strip().startswith("FAILED:")]
    assert "ppo/Pendulum-v1/nominal/seed=1" in line
    assert error in line, line
    client = MlflowClient(store_uri(tmp_path / "out"))
    parent, cells = parent_and_cells(client, name)
    assert parent.info.status == "FAILED"
    runs = {r.info.run_name: r.info.status for group in cells.values() for r in group}
    assert runs == {"ppo/Pendulum-v1/nominal/seed=0": "FINISHED"}  # seed 1 never started


def test_a_portable_study_runs_its_ray_tasks_in_portable_arithmetic(
    ray_head: RayHead, tmp_path: Path
) -> None:
    """``arithmetic: portable``: the cluster's workers were started without the mode, and the
    tasks still compute in it (the task's runtime environment), as each run's tags record."""
    study = ray_study(tmp_path, "ray-portable", {"kind": "ray", "address": ray_head.address})
    data = yaml.safe_load(study.read_text())
    study.write_text(yaml.safe_dump({**data, "arithmetic": "portable"}, sort_keys=False))
    done = subprocess.run(
        [sys.executable, "-m", "gppo.cli", "run", str(study)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    client = MlflowClient(store_uri(tmp_path / "out"))
    _, cells = parent_and_cells(client, "ray-portable")
    runs = [r for group in cells.values() for r in group]
    assert len(runs) == 2
    for run in runs:
        assert run.data.tags["gppo.arithmetic.mode"] == "portable"
        assert run.data.tags["gppo.arithmetic.aten"] == "AVX2"
        assert run.data.tags["gppo.arithmetic.mkl_cbwr"] == "COMPATIBLE"
