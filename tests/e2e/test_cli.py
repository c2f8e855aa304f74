"""The ``gppo-study train`` command: one-line errors with exit code 2, and a tiny real run."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch

from gppo.checkpoint import load_checkpoint
from gppo.cli import main


def _argv(out: Path, **options: str) -> list[str]:
    """``train`` arguments for a tiny PPO run on Pendulum-v1, with ``options`` replacing them.

    Keys are option names without the dashes (``eval_perturb`` -> ``--eval-perturb``).
    """
    base = {"algo": "ppo", "env": "Pendulum-v1", "steps": "64", "out": str(out)}
    base.update(options)
    argv = ["train"]
    for key, value in base.items():
        argv += [f"--{key.replace('_', '-')}", value]
    return argv


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``main`` in-process; argparse's SystemExit counts as the exit code it carries."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, captured.err


BAD_INPUTS = {
    "unknown env": ({"env": "Pendulm-v1"}, "Pendulum-v1"),
    "unknown algorithm": ({"algo": "nope"}, "nope"),
    "negative gravity scale": ({"perturb": "gravity=-0.5"}, "positive"),
    "zero mass scale": ({"perturb": "mass=0"}, "positive"),
    "wrong vector length": ({"perturb": "gravity=[0,-1]"}, "3 components"),
    "bad eval perturbation": ({"eval_perturb": "gravity=nope"}, "nope"),
    "zero steps": ({"steps": "0"}, "--steps"),
    "zero envs": ({"num_envs": "0"}, "--num-envs"),
    "unknown --set key": ({"set": "rollout_step=64"}, "rollout_steps"),
    "wrong --set type": ({"set": "rollout_steps=many"}, "rollout_steps"),
    "malformed --set": ({"set": "rollout_steps"}, "key=value"),
    "mujoco-only perturbation on Pendulum": ({"perturb": "mass=1.2"}, "Pendulum-v1"),
    "mujoco-only eval perturbation on Pendulum": ({"eval_perturb": "friction=0.8"}, "Pendulum-v1"),
    # Registered, but its code is gone from Gymnasium (mujoco-py): the newest version is named.
    "old env version": ({"env": "Walker2d-v3"}, "its newest version here is Walker2d-v5"),
    "not a device name": ({"device": "bogus"}, "device 'bogus': not a device name"),
    "a device these trainers do not run on": ({"device": "meta"}, "cpu or cuda, not meta"),
    "more threads than CPUs": ({"threads": str(4096)}, "4096 torch threads asked for"),
    "a perturbation MuJoCo cannot simulate": (
        {"env": "Walker2d-v5", "perturb": "mass=1e-300"},
        "Walker2d-v5/mass=1e-300: MuJoCo cannot simulate it: a singular inertia matrix",
    ),
    "an evaluation MuJoCo cannot simulate": (
        {"env": "Walker2d-v5", "eval_perturb": "mass=1e-300"},
        "MuJoCo cannot simulate it",
    ),
}


@pytest.mark.parametrize(("options", "fragment"), BAD_INPUTS.values(), ids=BAD_INPUTS.keys())
def test_bad_input_exits_2_with_one_line(
    options: dict[str, str], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Exit code 2, exactly one line on stderr naming the problem, no traceback, no output."""
    out = tmp_path / "run"
    code, _, err = _run(_argv(out, **options), capsys)
    lines = err.strip().splitlines()
    assert code == 2
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    assert fragment in lines[0]
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_device_is_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Asking for CUDA where there is none is a one-line usage error."""
    out = tmp_path / "run"
    code, _, err = _run(_argv(out, device="cuda"), capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "CUDA" in err
    assert not out.exists()


@pytest.mark.skipif(
    importlib.util.find_spec("Box2D") is not None, reason="needs a machine without box2d"
)
def test_an_env_whose_extra_is_not_installed_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A registered env whose dependency is missing: Gymnasium's own advice, in one line."""
    out = tmp_path / "run"
    code, _, err = _run(_argv(out, env="LunarLanderContinuous-v3"), capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert "'LunarLanderContinuous-v3' cannot be made here: Box2D is not installed" in err
    assert not out.exists()


def test_a_hundred_thousand_threads_is_one_line_not_a_crash(tmp_path: Path) -> None:
    """``--threads 100000``: torch dies of a segmentation fault making them; refused first. In
    a process of its own, so that a crash is this test's failure, not the suite's."""
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "gppo.cli", *_argv(out, threads="100000")]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert done.stderr.strip().splitlines() == [
        f"gppo-study: error: 100000 torch threads asked for; this process may use 1-"
        f"{len(os.sched_getaffinity(0))} CPUs"
    ]
    assert not out.exists()


def test_console_script_error(tmp_path: Path) -> None:
    """The installed ``gppo-study`` script: exit 2, one stderr line, no traceback."""
    script = Path(sys.executable).parent / "gppo-study"
    assert script.exists(), "the console script is not installed next to this Python"
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(script), *_argv(out, env="Walker2d-v9")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2
    assert len(lines) == 1, proc.stderr
    assert "Walker2d-v5" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_version(tmp_path: Path) -> None:
    """``gppo-study --version``: the installed package's version on stdout, exit code 0."""
    script = Path(sys.executable).parent / "gppo-study"
    proc = subprocess.run(
        [str(script), "--version"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == f"gppo-study {metadata.version('gppo-study')}\n"
    assert proc.stderr == ""


def test_a_locomotion_run_records_each_evaluation_episodes_forward_distance(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gppo.agent import Agent
    from gppo.envs import EnvSpec
    from gppo.evaluation import evaluate
    from gppo.run_core import EVAL_SEED_OFFSET

    out = tmp_path / "run"
    argv = [
        "train", "--algo", "ppo", "--env", "Hopper-v5", "--steps", "128", "--num-envs", "2",
        "--set", "rollout_steps=64", "--eval-episodes", "3", "--out", str(out),
    ]  # fmt: skip
    code, _, err = _run(argv, capsys)
    assert code == 0, err
    with (out / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    distances = [float(r["distance"]) for r in rows]
    # The same evaluation again, from the saved agent: the engine's x_position differences.
    agent = load_checkpoint(out / "checkpoint.pt").agent
    assert isinstance(agent, Agent)
    again = evaluate(agent, EnvSpec("Hopper-v5", num_envs=2), 3, seed=0 + EVAL_SEED_OFFSET)
    np.testing.assert_allclose(distances, again.distances, rtol=0, atol=1e-9)
    assert all(d != 0 for d in distances)


def test_tiny_successful_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 256-step PPO run writes its checkpoint, both evaluations, episodes and run.json."""
    out = tmp_path / "run"
    argv = [
        "train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "256", "--num-envs", "2",
        "--set", "rollout_steps=64", "--eval-episodes", "2", "--eval-perturb", "nominal",
        "--eval-perturb", "gravity=0.5", "--out", str(out),
    ]  # fmt: skip
    code, stdout, err = _run(argv, capsys)
    assert code == 0, err
    assert err == ""
    assert {p.name for p in out.iterdir()} >= {
        "checkpoint.pt", "evaluation.csv", "training_episodes.csv", "run.json",
    }  # fmt: skip

    with (out / "evaluation.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["perturbation"] for r in rows] == ["nominal"] * 2 + ["gravity=0.5"] * 2
    assert [int(r["length"]) for r in rows] == [200] * 4
    assert all(float(r["return"]) <= 0 for r in rows)
    assert all(math.isnan(float(r["distance"])) for r in rows)  # Pendulum has no x_position

    with (out / "training_episodes.csv").open(newline="") as f:
        assert next(csv.reader(f)) == ["episode", "return", "length"]

    run = json.loads((out / "run.json").read_text())
    assert run["algorithm"] == "ppo"
    assert run["env"] == "Pendulum-v1"
    assert run["perturbation"] == "nominal"
    assert run["num_envs"] == 2
    assert run["env_steps"] == 256
    assert run["config"]["rollout_steps"] == 64

    ckpt = load_checkpoint(out / "checkpoint.pt")
    assert ckpt.algorithm == "ppo"
    assert ckpt.env_steps == 256
    assert ckpt.config.rollout_steps == 64
    assert "gravity=0.5" in stdout


def test_a_second_train_into_the_same_out_is_refused_unless_forced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``train --out`` of a folder with an earlier run's results is refused in one line, the
    results left byte for byte; ``--force`` replaces them with the new run's."""
    out = tmp_path / "run"
    argv = [
        "train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "128", "--num-envs", "2",
        "--set", "rollout_steps=64", "--eval-episodes", "1", "--out", str(out),
    ]  # fmt: skip
    assert _run(argv, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, _, err = _run([*argv, "--seed", "1"], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert f"--out {out}: holds an earlier run (checkpoint.pt" in err
    assert "--force to replace it" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    code, _, err = _run([*argv, "--seed", "1", "--force"], capsys)
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["seed"] == 1


def test_set_reads_values_as_a_study_file_does() -> None:
    """``--set lr=1e30`` is a number (YAML 1.1 would read it as text), and a tag is refused."""
    from gppo.cli.train_command import parse_overrides
    from gppo.errors import UsageError

    assert parse_overrides(["a=1e30", "b=3e-4", "c=[64, 64]", "d=null"]) == {
        "a": 1e30,
        "b": 3e-4,
        "c": [64, 64],
        "d": None,
    }
    with pytest.raises(UsageError, match="YAML tags are not allowed"):
        parse_overrides(["a=!!python/name:os.system"])
