"""What a command writes to and reads from is checked before it starts: a folder that cannot be
made, Ray missing, a tracking server that does not answer, a damaged or foreign sqlite store.
Each is one line on stderr, exit code 2, nothing printed, and nothing created or changed.

Everything is real: folders the kernel refuses, a subprocess in which Ray cannot be imported, a
port with a bound socket and nobody listening, sqlite files truncated, overwritten or holding
other tables.
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient

from gppo.cli import main
from gppo.tracking.store import Store

STUDY = """\
name: pre
output: {output}
{tracking}seeds: 1
algorithms: [{{name: ppo, overrides: {{rollout_steps: 64, hidden: [16, 16]}}}}]
environments: [{{id: Pendulum-v1, steps: 256, num_envs: 2}}]
evaluation: {{episodes: 1}}
executor: {executor}
tuning:
  algorithm: ppo
  env: Pendulum-v1
  steps: 256
  seeds: 1
  trials: 1
  space: {{epochs: {{type: int, low: 2, high: 3}}}}
  pruner: {{kind: none}}
"""
LOCAL = "{kind: local, workers: 1}"


def write_study(
    root: Path, output: Path, tracking: str | None = None, executor: str = LOCAL
) -> Path:
    path = root / "study.yaml"
    line = "" if tracking is None else f"tracking: {tracking}\n"
    path.write_text(STUDY.format(output=output, tracking=line, executor=executor))
    return path


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file and folder under ``root``, with each file's bytes (``None`` for a folder)."""
    return {
        p.relative_to(root).as_posix(): None if p.is_dir() else p.read_bytes()
        for p in sorted(root.rglob("*"))
    }


def assert_one_line_error(code: int, out: str, err: str, *needles: str) -> None:
    """Exit code 2, nothing on stdout, one line on stderr that holds every needle."""
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert out == "", f"printed before the error:\n{out}"
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"


# ---------------------------------------------------------------------------------------------
# 1. A folder that cannot be made
# ---------------------------------------------------------------------------------------------

#: Folders that cannot be made, and what the error line says about each.
UNWRITABLE: dict[str, tuple[Callable[[Path], Path], str]] = {
    # /proc takes no new entries, even from root (for whom permission bits mean nothing).
    "in /proc": (lambda root: Path("/proc/gppo-test/out"), "No such file or directory"),
    "under a file": (lambda root: root / "a-file" / "out", "is a file"),
}
#: A tiny ``train`` into ``{folder}``.
TRAIN = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "64", "--out", "{folder}"]
#: Each command that writes a folder, with the folder as its output or ``--out``.
COMMANDS: dict[str, list[str]] = {
    "run": ["run", "{study}"],
    "tune": ["tune", "{study}"],
    "report --out": ["report", "{study}", "--out", "{folder}"],
    "train --out": TRAIN,
    "tune --export": ["tune", "{study}", "--export", "{folder}/best.yaml"],
}


@pytest.mark.parametrize("command", COMMANDS.values(), ids=COMMANDS.keys())
@pytest.mark.parametrize("where", UNWRITABLE.values(), ids=UNWRITABLE.keys())
def test_a_folder_that_cannot_be_made_is_one_line_before_anything(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: list[str],
    where: tuple[Callable[[Path], Path], str],
) -> None:
    if not sys.platform.startswith("linux") and "/proc" in str(where[0](tmp_path)):
        pytest.skip("/proc is Linux's")
    monkeypatch.chdir(tmp_path)  # a default folder (runs/...) would land here
    (tmp_path / "a-file").write_text("in the way\n")
    folder = where[0](tmp_path)
    # run and tune write the study's output; the others a folder of their own.
    output = folder if command[0] in ("run", "tune") and "--export" not in command else None
    study = write_study(tmp_path, output or tmp_path / "out")
    before = snapshot(tmp_path)
    argv = [a.format(study=study, folder=folder) for a in command]
    code, out, err = run_cli(argv, capsys)
    assert_one_line_error(code, out, err, str(folder))
    assert where[1] in err
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------------------------------------
# 2. Ray not installed
# ---------------------------------------------------------------------------------------------

#: A ``sitecustomize`` that makes ``import ray`` fail as it does where Ray is not installed.
NO_RAY = """\
import sys


class _NoRay:
    def find_spec(self, name, path=None, target=None):
        if name == "ray" or name.startswith("ray."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _NoRay())
"""


def test_the_ray_executor_without_ray_is_one_line_and_creates_nothing(tmp_path: Path) -> None:
    """``executor: {kind: ray}`` where Ray cannot be imported: one line that names the install.

    The test environment has Ray (the test dependency group installs it), so the CLI runs in
    a subprocess whose ``sitecustomize`` puts a finder first on ``sys.meta_path`` that refuses
    ``ray``: ``import ray`` then raises ``ModuleNotFoundError: No module named 'ray'`` with
    ``name == 'ray'``, exactly what Python raises where no ``ray`` package exists. The import
    system consults the finder before any path, so nothing else differs from a venv without
    Ray; the test first checks that the finder works.
    """
    blocker = tmp_path / "no-ray"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(NO_RAY)
    inherited = os.environ.get("PYTHONPATH")
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(blocker), *([inherited] if inherited else [])]),
    }
    work = tmp_path / "work"
    work.mkdir()
    probe = subprocess.run(
        [sys.executable, "-c", "import ray"], env=env, capture_output=True, text=True, timeout=60
    )
    assert probe.returncode != 0
    assert "ModuleNotFoundError: No module named 'ray'" in probe.stderr

    study = write_study(work, work / "out", executor="{kind: ray, address: 127.0.0.1:6379}")
    before = snapshot(work)
    proc = subprocess.run(
        [sys.executable, "-m", "gppo.cli", "run", str(study)],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert_one_line_error(
        proc.returncode,
        proc.stdout,
        proc.stderr,
        "study.yaml: executor.kind: ray: Ray is not installed",
        "pip install -c constraints.txt -e .[ray]",
    )
    assert snapshot(work) == before


# ---------------------------------------------------------------------------------------------
# 3. A tracking server that does not answer
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def silent_port() -> Iterator[int]:
    """A localhost port bound for the test's duration with nobody listening on it: every
    connection is refused, and no other process can take the port meanwhile."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        yield int(sock.getsockname()[1])


@pytest.mark.timeout(40)  # today's behaviour: MLflow retries for minutes
@pytest.mark.parametrize("command", ["status", "run", "report", "tune"])
def test_a_tracking_server_that_does_not_answer_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], silent_port: int, command: str
) -> None:
    address = f"http://127.0.0.1:{silent_port}"
    study = write_study(tmp_path, tmp_path / "out", tracking=address)
    before = snapshot(tmp_path)
    code, out, err = run_cli([command, str(study)], capsys)
    assert_one_line_error(code, out, err, address, "does not answer", "Connection refused")
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------------------------------------
# 4. A damaged or foreign sqlite store
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_stores(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The bytes of a real MLflow store (an experiment with runs and metrics) and of a real
    Optuna storage (a study with trials), made by MLflow and Optuna themselves."""
    root = tmp_path_factory.mktemp("stores")
    client = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    experiment = client.create_experiment("pre")
    for _ in range(3):
        run = client.create_run(experiment)
        for step in range(20):
            client.log_metric(run.info.run_id, "m", step, step=step)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=f"sqlite:///{root / 'optuna.db'}", study_name="pre")
    study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=5)
    return {
        "mlflow": (root / "mlflow.db").read_bytes(),
        "optuna": (root / "optuna.db").read_bytes(),
    }


def _foreign_sqlite(path: Path) -> None:
    with contextlib.closing(sqlite3.connect(path)) as conn:
        conn.execute("CREATE TABLE measurements (id INTEGER PRIMARY KEY, value REAL)")
        conn.execute("INSERT INTO measurements (value) VALUES (1.5)")
        conn.commit()


def _migration_cut_short(good: bytes, path: Path) -> None:
    """The store as a full disk leaves one inside an Alembic batch migration: the copy of a
    table, under Alembic's temporary name, beside the original."""
    path.write_bytes(good)
    with contextlib.closing(sqlite3.connect(path)) as conn:
        conn.execute("CREATE TABLE _alembic_tmp_runs (run_uuid VARCHAR(32) PRIMARY KEY)")
        conn.commit()


#: How a store goes bad, and what the one line says: the sqlite error, or what is missing.
DAMAGE: dict[str, tuple[Callable[[bytes, Path], None], str]] = {
    "truncated to half": (
        lambda good, path: path.write_bytes(good[: len(good) // 2]),
        "database disk image is malformed",
    ),
    "random bytes": (
        lambda good, path: path.write_bytes(random.Random(0).randbytes(len(good) // 2)),
        "file is not a database",
    ),
    "unrelated tables": (lambda good, path: _foreign_sqlite(path), "holds the tables measurements"),
    # sqlite reads an empty file as an empty database, which MLflow and Optuna fill with tables.
    "emptied to 0 bytes": (lambda good, path: path.write_bytes(b""), "an empty file (0 bytes)"),
    "a migration cut short": (
        lambda good, path: _migration_cut_short(good, path),
        "table _alembic_tmp_runs is left over",
    ),
}


@pytest.mark.parametrize("command", ["status", "run", "report", "tune"])
@pytest.mark.parametrize("damage", DAMAGE.values(), ids=DAMAGE.keys())
def test_a_damaged_or_foreign_mlflow_store_is_one_line_and_left_as_it_is(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    real_stores: dict[str, bytes],
    damage: tuple[Callable[[bytes, Path], None], str],
    command: str,
) -> None:
    output = tmp_path / "out"
    output.mkdir()
    db = output / "mlflow.db"
    damage[0](real_stores["mlflow"], db)
    study = write_study(tmp_path, output)
    before = snapshot(tmp_path)
    code, out, err = run_cli([command, str(study)], capsys)
    assert_one_line_error(code, out, err, f"MLflow store {db}", damage[1])
    assert snapshot(tmp_path) == before  # the store's bytes, and no lock or report beside it


@pytest.mark.parametrize("damage", DAMAGE.values(), ids=DAMAGE.keys())
def test_a_damaged_or_foreign_optuna_storage_is_one_line_and_left_as_it_is(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    real_stores: dict[str, bytes],
    damage: tuple[Callable[[bytes, Path], None], str],
) -> None:
    output = tmp_path / "out"
    output.mkdir()
    db = output / "optuna.db"
    damage[0](real_stores["optuna"], db)
    study = write_study(tmp_path, output)
    before = snapshot(tmp_path)
    code, out, err = run_cli(["tune", str(study)], capsys)
    assert_one_line_error(code, out, err, f"Optuna storage {db}", damage[1])
    assert snapshot(tmp_path) == before


def test_a_store_left_by_a_crash_inside_a_write_is_not_refused(
    tmp_path: Path, real_stores: dict[str, bytes]
) -> None:
    """A process killed inside a write leaves a hot journal, which sqlite cannot read past in
    read-only mode; the check lets it through, and the store's next writer rolls it back."""
    from gppo.tracking.preflight import check_tracking_store

    db = tmp_path / "mlflow.db"
    db.write_bytes(real_stores["mlflow"])
    crash = (
        "import os, sqlite3, sys\n"
        "conn = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
        "conn.execute('PRAGMA cache_size = 1')\n"  # spill pages to the file before commit
        "conn.execute('BEGIN')\n"
        "conn.execute('DELETE FROM metrics')\n"
        "os._exit(0)\n"
    )
    subprocess.run([sys.executable, "-c", crash, str(db)], check=True, timeout=60)
    journal = tmp_path / "mlflow.db-journal"
    assert journal.is_file(), "no journal was left"
    assert journal.stat().st_size > 0, "the journal is empty (not hot)"
    uri = f"sqlite:///{db}"
    check_tracking_store(uri)
    store = Store(uri)
    experiment_id = store.find_experiment("pre")
    assert experiment_id is not None
    runs = store.runs(experiment_id)
    assert len(store.metric_history(runs[0].run_id, "m")) == 20  # rolled back


@contextlib.contextmanager
def small_disk(where: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``where`` (root and a kernel that lets it, else skip)."""
    where.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
        capture_output=True,
        text=True,
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip() or mount.returncode}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_a_full_disk_while_the_store_is_made_leaves_nothing_that_blocks_the_rerun(
    tmp_path: Path,
) -> None:
    """A disk too small for MLflow's schema: one line saying so, no half-made store; the same
    study, once there is room on that disk, runs to the end (a half-made store used to fail
    every later attempt with "_alembic_tmp_experiments already exists"). The command runs as
    the console script does, in a process of its own."""
    command = [sys.executable, "-m", "gppo.cli", "run"]
    with small_disk(tmp_path / "disk", "64k") as disk:
        output = disk / "out"
        study = write_study(tmp_path, output)
        done = subprocess.run([*command, str(study)], capture_output=True, text=True, timeout=300)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, done.stderr
        assert len(lines) == 1, done.stderr
        assert "Traceback" not in done.stderr
        assert f"MLflow store {output / 'mlflow.db'}: could not be created" in lines[0]
        assert "database or disk is full" in lines[0]
        assert [p.name for p in output.iterdir() if not p.name.endswith(".lock")] == []
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        done = subprocess.run([*command, str(study)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert "1 finished, 0 failed" in done.stdout


@pytest.mark.parametrize(
    ("storage", "said"),
    [
        pytest.param("mysql://u:secret@[::1", "not a valid URL (Invalid IPv6 URL)", id="ipv6"),
        pytest.param("postgresql://u:secret@h:99999/db", "Port out of range", id="port"),
        pytest.param("sqlite:///:memory:", "a sqlite database in memory", id="memory"),
    ],
)
def test_an_optuna_storage_that_cannot_keep_a_search_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], storage: str, said: str
) -> None:
    study = write_study(tmp_path, tmp_path / "out")
    before = snapshot(tmp_path)
    code, out, err = run_cli(["tune", str(study), "--storage", storage], capsys)
    assert_one_line_error(code, out, err, "Optuna storage", said)
    assert "secret" not in err
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("command", ["status", "run", "report"])
def test_databricks_without_credentials_is_one_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
) -> None:
    """MLflow answers a Databricks store without credentials with a traceback."""
    monkeypatch.delenv("DATABRICKS_HOST", raising=False)
    monkeypatch.setenv("DATABRICKS_CONFIG_FILE", str(tmp_path / "no-such.cfg"))
    study = write_study(tmp_path, tmp_path / "out", tracking="databricks")
    before = snapshot(tmp_path)
    code, out, err = run_cli([command, str(study)], capsys)
    assert_one_line_error(code, out, err, "MLflow store databricks: no Databricks credentials")
    assert snapshot(tmp_path) == before
