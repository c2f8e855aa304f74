"""Arithmetic modes (gppo.arithmetic): native runs this CPU's kernels with MKL made independent
of memory layout; portable pins every library's kernels, whatever the environment forced, and
every process of a study inherits the mode and records it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest
import torch
import yaml
from portable_reference import train_one
from study_helpers import study_runs

from gppo import arithmetic
from gppo.algorithms import Budget, get_algorithm
from gppo.envs import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.errors import UsageError
from gppo.run_core import EvaluationPlan, RunPlan, execute

#: The variables a test's child process must not inherit from the suite's own environment.
MODE_KEYS = (*arithmetic.PORTABLE, "GPPO_ARITHMETIC", "GPPO_ARITHMETIC_RESTARTED")


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without any arithmetic setting, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in MODE_KEYS}
    return {**env, **extra}


def python(code: str, env: dict[str, str]) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return done.stdout.strip()


# ---------------------------------------------------------------------------------------------
# The environments the modes set
# ---------------------------------------------------------------------------------------------


def test_portable_overrides_every_setting_the_environment_had() -> None:
    base = {"ATEN_CPU_CAPABILITY": "avx512", "MKL_CBWR": "AUTO", "OMP_NUM_THREADS": "8", "X": "1"}
    env = arithmetic.environment("portable", base)
    assert env["X"] == "1"
    assert {k: env[k] for k in arithmetic.PORTABLE} == dict(arithmetic.PORTABLE)


def test_native_takes_the_portable_pins_out_and_keeps_a_users_own_settings() -> None:
    env = arithmetic.environment("native", {**arithmetic.PORTABLE, "OMP_NUM_THREADS": "4"})
    assert env["GPPO_ARITHMETIC"] == "native"
    assert "ATEN_CPU_CAPABILITY" not in env
    assert "NPY_DISABLE_CPU_FEATURES" not in env
    assert env["MKL_CBWR"] == arithmetic.NATIVE_MKL  # the portable branch replaced
    assert env["OMP_NUM_THREADS"] == "4"  # not the pin: the user's own
    assert arithmetic.environment("native", {"MKL_CBWR": "AVX2"})["MKL_CBWR"] == "AVX2"


def test_importing_gppo_puts_mkl_in_its_reproducible_mode_unless_told_otherwise() -> None:
    code = "import os, gppo; print(os.environ['MKL_CBWR'])"
    assert python(code, clean_env()) == "AUTO"
    assert python(code, clean_env(MKL_CBWR="COMPATIBLE")) == "COMPATIBLE"


def test_apply_in_a_fresh_interpreter_pins_numpy_and_torch() -> None:
    code = (
        "import json, gppo.arithmetic as a; a.apply('portable'); import numpy, torch; "
        "from numpy._core._multiarray_umath import __cpu_features__ as f; "
        "print(json.dumps({**a.describe(), 'v4': f.get('X86_V4', False)}))"
    )
    described = json.loads(python(code, clean_env(ATEN_CPU_CAPABILITY="default")))
    assert described["mode"] == "portable"
    assert described["aten"] == "AVX2"
    assert described["mkl_cbwr"] == "COMPATIBLE"
    assert described["threads"] == "1"
    assert described["v4"] is False


# ---------------------------------------------------------------------------------------------
# Refusals, each one line
# ---------------------------------------------------------------------------------------------


def test_portable_is_refused_on_a_cpu_without_avx2_and_fma(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(arithmetic.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(arithmetic, "cpu_flags", lambda: {"sse2", "avx"})
    with pytest.raises(UsageError, match=r"needs AVX2 with FMA .* lacks avx2, fma"):
        arithmetic.check_supported("portable")
    arithmetic.check_supported("native")  # native runs anywhere


def test_portable_is_refused_off_x86(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(arithmetic.platform, "machine", lambda: "aarch64")
    with pytest.raises(UsageError, match="this machine is aarch64"):
        arithmetic.check_supported("portable")


def test_portable_cannot_be_applied_once_numpy_and_torch_are_loaded() -> None:
    assert "numpy" in sys.modules
    assert "torch" in sys.modules
    with pytest.raises(UsageError, match="must be chosen before numpy and torch is imported"):
        arithmetic.apply("portable")
    assert os.environ.get("GPPO_ARITHMETIC", "native") == "native"  # nothing changed


def test_an_unknown_mode_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GPPO_ARITHMETIC", "fast")
    with pytest.raises(UsageError, match="GPPO_ARITHMETIC='fast': the arithmetic is one of"):
        arithmetic.current()


def test_the_mode_variable_alone_does_not_make_a_process_portable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Set after torch loaded, the variable is a claim the libraries do not honour: refused,
    naming what is not pinned."""
    monkeypatch.setenv("GPPO_ARITHMETIC", "portable")
    with pytest.raises(
        UsageError, match=r"not every library is pinned: ATEN_CPU_CAPABILITY=None"
    ) as refused:
        arithmetic.current()
    # torch's kernels are named only where they are wider than AVX2: on an AVX2-only CPU its
    # own choice is the portable one.
    wider = torch.backends.cpu.get_cpu_capability() != "AVX2"
    assert ("torch runs its" in str(refused.value)) == wider
    assert "not pinned" in arithmetic.describe()["mode"]


def test_a_restart_that_did_not_pin_the_libraries_is_reported_not_repeated(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """This process (torch loaded with its own kernels) stands for a restarted one whose
    libraries ignored the settings: ``enter`` says what is not pinned instead of restarting."""
    monkeypatch.setenv("GPPO_ARITHMETIC_RESTARTED", "portable")
    with pytest.raises(UsageError, match="restarted with its settings, but not every library"):
        arithmetic.enter("portable", may_restart=True)


def _tiny_plan(mode: arithmetic.Mode) -> RunPlan:
    nominal = parse_perturbation("nominal")
    return RunPlan(
        "ppo",
        EnvSpec("Pendulum-v1", num_envs=1),
        0,
        Budget(64),
        EvaluationPlan((nominal,), 1),
        get_algorithm("ppo").make_config(
            {"rollout_steps": 32, "minibatch_size": 32, "epochs": 1, "hidden": [8]}
        ),
        arithmetic=mode,
    )


def test_a_run_of_another_mode_than_its_process_is_refused_before_it_trains() -> None:
    with pytest.raises(UsageError, match="asks for arithmetic portable, but its process"):
        execute(_tiny_plan("portable"))
    assert execute(_tiny_plan("native")).arithmetic["mode"] == "native"


def test_portable_runs_on_one_thread_only() -> None:
    plan = _tiny_plan("portable")
    with pytest.raises(UsageError, match="one thread; 2 threads asked for"):
        RunPlan(**{**plan.__dict__, "threads": 2}).check()


# ---------------------------------------------------------------------------------------------
# Portable overrides what the machine would choose; native does not
# ---------------------------------------------------------------------------------------------


def _without_arithmetic(record: dict[str, object]) -> dict[str, object]:
    return {k: v for k, v in record.items() if k != "arithmetic"}


@pytest.mark.slow
def test_portable_gives_the_same_bits_whatever_kernels_the_environment_forces(
    tmp_path: Path,
) -> None:
    """One PPO run four times: with the widest kernels this CPU has forced before the mode
    applies, and with the narrowest, in portable and in native arithmetic."""
    widest = torch.backends.cpu.get_cpu_capability().lower()  # this process is native
    forced = {
        "wide": clean_env(ATEN_CPU_CAPABILITY=widest, MKL_CBWR="AUTO"),
        "narrow": clean_env(
            ATEN_CPU_CAPABILITY="default", MKL_CBWR="COMPATIBLE", ONEDNN_MAX_CPU_ISA="SSE41"
        ),
    }
    records = {
        (mode, name): train_one("ppo", tmp_path / f"{mode}-{name}", env, mode)
        for mode in ("portable", "native")
        for name, env in forced.items()
    }
    portable = [records["portable", name] for name in forced]
    assert {r["arithmetic"]["aten"] for r in portable} == {"AVX2"}
    assert _without_arithmetic(portable[0]) == _without_arithmetic(portable[1])
    native = [records["native", name] for name in forced]
    assert native[0]["arithmetic"]["aten"] == widest.upper()
    assert native[1]["arithmetic"]["aten"] == "DEFAULT"
    # Without the mode the forced kernels decide, and they round differently.
    assert native[0]["tensors"] != native[1]["tensors"]


# ---------------------------------------------------------------------------------------------
# A study's processes inherit the mode; the report says it; a study keeps its mode
# ---------------------------------------------------------------------------------------------


def portable_study(root: Path, seeds: int = 1, mode: str = "portable") -> Path:
    path = root / "study.yaml"
    study = {
        "name": "portable-study",
        "output": str(root / "out"),
        "seeds": seeds,
        "arithmetic": mode,
        "algorithms": [
            {"name": "ppo", "overrides": {"rollout_steps": 64, "epochs": 1, "hidden": [8]}}
        ],
        "environments": [{"id": "Pendulum-v1", "steps": 256, "num_envs": 2}],
        "evaluation": {"episodes": 2},
        "executor": {"kind": "local", "workers": 1},
    }
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


def cli(argv: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "gppo.cli", *argv], env=env, capture_output=True, text=True
    )


def cell_runs(root: Path) -> list[mlflow.entities.Run]:
    return study_runs(root / "out", "portable-study", "cell")


@pytest.mark.slow
def test_a_portable_study_computes_portably_in_its_workers_and_keeps_its_mode(
    tmp_path: Path,
) -> None:
    study = portable_study(tmp_path)
    done = cli(["run", str(study)], clean_env())
    assert done.returncode == 0, done.stdout + done.stderr
    (run,) = cell_runs(tmp_path)
    tags = run.data.tags
    # The cell ran in a worker forked from the runner's fork server, both started portable.
    assert tags["gppo.arithmetic.mode"] == "portable"
    assert tags["gppo.arithmetic.aten"] == "AVX2"
    assert tags["gppo.arithmetic.mkl_cbwr"] == "COMPATIBLE"
    assert tags["gppo.arithmetic.threads"] == "1"

    report = tmp_path / "report"
    done = cli(["report", str(study), "--quick", "--out", str(report)], clean_env())
    assert done.returncode == 0, done.stdout + done.stderr
    provenance = json.loads((report / "provenance.json").read_text())
    assert provenance["arithmetic"]["modes"] == {"portable": 1}
    assert [r["arithmetic"] for r in provenance["runs"]] == ["portable"]
    assert (
        "arithmetic mode of the runs (gppo.arithmetic): portable 1 run"
        in (report / "report.md").read_text()
    )

    # Grown by a seed, now native: refused, naming the runs, and nothing is added.
    grown = portable_study(tmp_path, seeds=2, mode="native")
    done = cli(["run", str(grown)], clean_env())
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1, done.stderr
    assert "arithmetic: native, but 1 of the study's runs were computed in another" in done.stderr
    assert "ppo/Pendulum-v1/nominal/seed=0" in done.stderr
    assert len(cell_runs(tmp_path)) == 1
