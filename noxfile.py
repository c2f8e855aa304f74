"""CI and developer sessions. ``nox`` alone runs ``tests``; CI runs ``lint ci`` (``ci`` is
``typecheck`` and ``tests`` in one environment).

Every install goes through ``constraints.txt`` so sessions get exactly the pinned stack.
``image`` (not run by default or by CI) builds the Dockerfile with buildah and tests the image.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import urllib.request
from contextlib import closing
from pathlib import Path

import nox

nox.options.sessions = ["tests"]
nox.options.default_venv_backend = "venv"

PYTHON = "3.11"
PYPROJECT = nox.project.load_toml("pyproject.toml")
CONSTRAINTS = ("-c", "constraints.txt")


def install_project(session: nox.Session, *groups: str) -> None:
    """The package with its runtime dependencies, plus the named dependency groups."""
    extra = [req for group in groups for req in nox.project.dependency_groups(PYPROJECT, group)]
    session.install(*CONSTRAINTS, "-e", ".", *extra)


def run_tests(session: nox.Session) -> None:
    """pytest on one xdist worker per core, each test module kept on one worker
    (tests/conftest.py); the session's extra arguments go to pytest."""
    session.run("pytest", "-n", "auto", "--dist", "loadgroup", *session.posargs)


def run_typecheck(session: nox.Session) -> None:
    """mypy --strict over the package (its settings are pyproject.toml's)."""
    session.run("mypy")


@nox.session(python=PYTHON)
def ci(session: nox.Session) -> None:
    """What CI runs, with ``lint``: mypy, then the test suite, in one environment, so that the
    whole stack (torch, MLflow, Ray, ...) is installed once rather than once per session. Extra
    arguments go to pytest."""
    install_project(session, "test", "typecheck")
    run_typecheck(session)
    run_tests(session)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The test suite (CPU, minutes). Extra arguments go to pytest."""
    install_project(session, "test")
    run_tests(session)


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff (lint and format check) over the code, hadolint over the Dockerfile."""
    session.install(*CONSTRAINTS, *nox.project.dependency_groups(PYPROJECT, "lint"))
    session.run("ruff", "check", "gppo", "tests", "benchmarks", "noxfile.py")
    session.run("ruff", "format", "--check", "gppo", "tests", "benchmarks", "noxfile.py")
    session.run("hadolint", "Dockerfile")


@nox.session(python=PYTHON)
def typecheck(session: nox.Session) -> None:
    """mypy --strict over the package."""
    install_project(session, "typecheck")
    run_typecheck(session)


@nox.session(python=PYTHON)
def smoke(session: nox.Session) -> None:
    """One tiny training run end to end through the console script."""
    install_project(session)
    out = session.create_tmp()
    session.run(
        "gppo-study",
        "train",
        "--algo",
        "ppo",
        "--env",
        "InvertedPendulum-v5",
        "--steps",
        "4096",
        "--eval-episodes",
        "5",
        "--eval-perturb",
        "nominal",
        "--eval-perturb",
        "gravity=0.5",
        "--out",
        f"{out}/smoke",
    )


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Throughput and learning benchmarks (long; not part of CI). Pass a script name to pick."""
    install_project(session, "bench")
    scripts = session.posargs or ["benchmarks/throughput.py", "benchmarks/learning.py"]
    for script in scripts:
        session.run("python", script)


# ``nox -s image``: the Dockerfile built and run without a Docker engine or an image registry.
BASE_IMAGE = "localhost/gppo-base:bookworm-py3.11"
BASE_PACKAGES = "python3.11,python3.11-venv,python3-distutils"  # venv needs distutils (virtual)
BASE_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
IMAGE = "localhost/gppo-study:nox"
TORCH_INDEX = "https://download.pytorch.org/whl/cpu"  # the Dockerfile's default TORCH_INDEX
CA_BUNDLE = "/etc/ssl/certs/ca-certificates.crt"
MOUNT = "/home/gppo/work/runs"  # where the host's output folder appears in the container
IMAGE_STUDY = f"""\
name: image-check
output: {MOUNT}/study
seeds: 1
algorithms:
  - name: ppo
environments:
  - id: InvertedPendulum-v5
    steps: 4096
perturbations:
  train: [nominal]
  evaluate: [nominal]
evaluation:
  episodes: 2
executor:
  kind: local
  workers: 1
"""


def _output(*args: str) -> str:
    """A command's standard output, stripped (for ids and paths; failures raise)."""
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout.strip()


def _image_exists(name: str) -> bool:
    inspect = ["buildah", "inspect", "--type", "image", name]
    return subprocess.run(inspect, capture_output=True, check=False).returncode == 0


def _build_base(session: nox.Session) -> None:
    """Debian bookworm with Python 3.11 (the same as python:3.11-slim's), committed by buildah."""
    rootfs = Path(session.create_tmp()).resolve() / "base-rootfs"
    shutil.rmtree(rootfs, ignore_errors=True)
    session.run(
        "debootstrap", "--variant=minbase", f"--include={BASE_PACKAGES}", "bookworm", str(rootfs)
    )
    # Like the slim image: no downloaded packages or package lists.
    for junk in [*rootfs.glob("var/cache/apt/archives/*.deb"), *rootfs.glob("var/lib/apt/lists/*")]:
        if junk.is_file():
            junk.unlink()
    container = _output("buildah", "from", "scratch")
    try:
        mount = _output("buildah", "mount", container)
        session.run("cp", "-a", f"{rootfs}/.", mount)
        session.run("buildah", "umount", container)
        session.run(
            "buildah",
            "config",
            "--env",
            f"PATH={BASE_PATH}",
            "--env",
            "LANG=C.UTF-8",
            "--cmd",
            "/bin/bash",
            container,
        )
        session.run("buildah", "commit", "--rm", container, BASE_IMAGE)
    except BaseException:
        subprocess.run(["buildah", "rm", container], check=False, capture_output=True)
        raise
    finally:
        shutil.rmtree(rootfs, ignore_errors=True)


def _torch_version() -> str:
    match = re.search(r"^torch==(\S+)$", Path("constraints.txt").read_text(), flags=re.MULTILINE)
    assert match is not None, "constraints.txt pins no torch"
    return match.group(1)


def _local_torch_wheels(session: nox.Session) -> Path | None:
    """A folder with the pinned torch's CPU wheel, if this machine's pip has it without an index
    (its find-links, e.g. PIP_FIND_LINKS=DIR); cached in nox's cache folder."""
    folder = Path(session.cache_dir).resolve() / "torch-cpu-wheels"
    pattern = f"torch-{_torch_version()}+cpu-cp311-*.whl"
    if not any(folder.glob(pattern)):
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--quiet",
                "--no-index",
                "--no-deps",
                "--only-binary=:all:",
                "--python-version",
                "3.11",
                "-c",
                "constraints.txt",
                "-d",
                str(folder),
                "torch",
            ],
            check=False,
            capture_output=True,
        )
    return folder if any(folder.glob(pattern)) else None


def _reachable(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=10):
            return True
    except OSError:
        return False


@nox.session(python=False)
def image(session: nox.Session) -> None:
    """Build the Dockerfile with buildah on a local Debian base and test the image (root; minutes).

    No Docker engine or image registry is needed: the base (Debian bookworm's Python 3.11) is made
    with debootstrap once and kept as BASE_IMAGE; pip inside the build reaches the package index.
    torch's CPU wheel comes from this machine's pip (find-links) if it has one, else from
    PyTorch's CPU index. In the image, as its non-root user, a tiny training run and a tiny study
    write to a folder mounted from the host, and their files are then checked from here.
    """
    missing = [tool for tool in ("buildah", "debootstrap") if shutil.which(tool) is None]
    if missing:
        session.error(
            f"nox -s image needs {' and '.join(missing)}: apt-get install buildah debootstrap"
        )
    if os.geteuid() != 0:
        session.error("nox -s image runs as root (debootstrap, buildah's chroot isolation)")

    if not _image_exists(BASE_IMAGE):
        session.log(f"building the base image {BASE_IMAGE} (once)")
        _build_base(session)
    else:
        session.log(f"base image {BASE_IMAGE} exists (buildah rmi it to rebuild)")

    build = [
        "buildah",
        "bud",
        "--layers",
        "--isolation=chroot",
        "--network=host",
        "--build-arg",
        f"BASE={BASE_IMAGE}",
        "-f",
        "Dockerfile",
        "-t",
        IMAGE,
    ]
    if Path(CA_BUNDLE).is_file():  # the machine's CA bundle, for pip's HTTPS in the build
        build += ["-v", f"{CA_BUNDLE}:{CA_BUNDLE}:ro"]
    wheels = _local_torch_wheels(session)
    if wheels is not None:
        session.log(f"torch's CPU wheel from {wheels}")
        build += [
            "-v",
            f"{wheels}:/wheels:ro",
            "--build-arg",
            "TORCH_INDEX=",
            "--build-arg",
            "WHEELS=/wheels",
        ]
    elif not _reachable(f"{TORCH_INDEX}/torch/"):
        session.error(
            f"no torch=={_torch_version()} CPU wheel: {TORCH_INDEX} is out of reach and this "
            "machine's pip has none locally (put it in a folder, set PIP_FIND_LINKS=FOLDER)"
        )
    session.run(*build, ".")

    def check(ok: bool, what: str) -> None:
        if not ok:
            session.error(f"image check failed: {what}")

    config = json.loads(_output("buildah", "inspect", "--type", "image", IMAGE))["OCIv1"]["config"]
    check(config.get("User") == "1000:1000", f"USER is {config.get('User')!r}, not 1000:1000")
    check(config.get("Entrypoint") == ["gppo-study"], f"ENTRYPOINT is {config.get('Entrypoint')}")

    out = Path(session.create_tmp()).resolve() / "image-check"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    (out / "study.yaml").write_text(IMAGE_STUDY)
    os.chown(out, 1000, 1000)  # the image's user writes here
    container = _output("buildah", "from", IMAGE)
    try:
        run = ["buildah", "run", "--isolation", "chroot", "-v", f"{out}:{MOUNT}", container, "--"]
        uid = _output(*run, "id", "-u")
        check(uid == "1000", f"the image runs as uid {uid}, not 1000")
        session.run(
            *run,
            "gppo-study",
            "train",
            "--algo",
            "ppo",
            "--env",
            "InvertedPendulum-v5",
            "--steps",
            "2048",
            "--eval-episodes",
            "2",
            "--out",
            f"{MOUNT}/train",
        )
        session.run(*run, "gppo-study", "run", f"{MOUNT}/study.yaml")
    finally:
        subprocess.run(["buildah", "rm", container], check=False, capture_output=True)

    # From outside: the files exist, belong to the image's user, and read back.
    train = out / "train"
    for name in ("run.json", "evaluation.csv", "training_episodes.csv", "checkpoint.pt"):
        path = train / name
        check(path.is_file() and path.stat().st_uid == 1000, f"{path} not written by uid 1000")
    run_json = json.loads((train / "run.json").read_text())
    check(run_json["algorithm"] == "ppo" and run_json["env_steps"] >= 2048, f"run.json: {run_json}")
    with (train / "evaluation.csv").open(newline="") as f:
        evaluation = list(csv.DictReader(f))
    check(len(evaluation) == 2, f"evaluation.csv has {len(evaluation)} episodes, not 2")
    db = out / "study" / "mlflow.db"
    with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as conn:
        runs = conn.execute(
            "SELECT r.name, r.status FROM runs r JOIN experiments e USING (experiment_id) "
            "WHERE e.name = 'image-check'"
        ).fetchall()
    names = {name for name, _ in runs}
    check("ppo/InvertedPendulum-v5/nominal/seed=0" in names, f"MLflow runs: {runs}")
    check(all(status == "FINISHED" for _, status in runs), f"MLflow runs: {runs}")
    evaluations = list((out / "study" / "artifacts").glob("*/artifacts/evaluation.csv"))
    check(len(evaluations) == 1, f"study evaluation files: {evaluations}")
    mean = sum(float(row["return"]) for row in evaluation) / len(evaluation)
    session.log(
        f"image {IMAGE} OK: train -> {train} (evaluation return {mean:.1f}), "
        f"study -> {db} ({len(runs)} MLflow runs, all FINISHED)"
    )
