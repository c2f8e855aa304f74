"""Which kernels the numerical libraries run: this CPU's fastest (``native``), or one common set
that every x86-64 CPU with AVX2 and FMA runs alike (``portable``).

PyTorch, its BLAS (MKL on x86 wheels), oneDNN and NumPy each pick their kernels at run time by
the CPU they find, and kernels for different instruction sets round differently: the same seed
gives other weights, episodes and returns on another CPU. Two settings follow from that:

- ``native`` (the default): every library takes the fastest kernels this CPU has. MKL runs in
  conditional numerical reproducibility (``MKL_CBWR=AUTO``): without it MKL may choose a
  code path by the memory alignment of its operands, so an agent loaded from a checkpoint (its
  tensors laid out anew) did not act bit for bit like the one that was saved, on an AMD EPYC.
  Same seed, same CPU kind: the same digits. Another CPU kind: other digits.
- ``portable``: every library is pinned, before it loads, to kernels every x86-64-v3 CPU has
  (AVX2 with FMA): ATen's own kernels to its AVX2 build, MKL to its ``COMPATIBLE`` branch (the
  only fixed branch MKL honours on non-Intel CPUs: on those it treats ``AVX2`` as ``AUTO``),
  oneDNN to AVX2, NumPy's run-time dispatch to its x86-64-v3 loops, one thread for the math.

The settings are environment variables, read by each library when it loads or first computes,
so a mode must be in a process's environment before NumPy and torch are imported. The
``gppo-study`` commands restart themselves with the mode's environment when a study or
``--arithmetic`` asks for another mode than the process has (:func:`enter`); workers and Ray
tasks inherit it from the runner (Ray through the task's runtime environment). A Python program
calls :func:`apply` before it imports NumPy or torch. :func:`current` says which mode a process
is in, checked against what torch and NumPy report; :func:`describe` is what a run records.

What needs no pin, and what the mode cannot pin: MuJoCo 4.0's library is AVX code without
FMA instructions and without a CPU check (read off its disassembly), so it runs the same
instructions everywhere; the maths functions it calls (glibc's ``exp``, ``sin``, ``pow``...)
choose an FMA variant on every CPU with FMA, so every CPU the mode runs on takes the same one,
but their rounding is the C library's: its version is recorded (``libc``). MKL's
``COMPATIBLE`` branch is Intel's promise for Intel and compatible CPUs, checked across
machines by the portable reference record (``reports/portable/``).
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Literal, get_args

from gppo.errors import UsageError

Mode = Literal["native", "portable"]
MODES: tuple[str, ...] = get_args(Mode)

#: The variable that names a process's mode (absent: ``native``).
MODE_VARIABLE = "GPPO_ARITHMETIC"
#: Set by :func:`enter` on the process it restarts into a mode, so that a restart that still
#: does not put the libraries in the mode is reported instead of repeated.
RESTARTED_VARIABLE = "GPPO_ARITHMETIC_RESTARTED"

#: MKL's setting in native mode: conditional numerical reproducibility on the branch MKL picks
#: for this CPU, so that results do not depend on the operands' memory alignment. Not STRICT
#: (which also makes some routines independent of the thread count): runs train on one thread,
#: and DDPG trained 1.02-1.34x as fast without STRICT on an AMD EPYC (reports/benchmarks.md).
NATIVE_MKL = "AUTO"

#: NumPy 2.4's dispatched groups beyond x86-64-v3 (``numpy._core._multiarray_umath
#: .__cpu_dispatch__``: X86_V3, X86_V4, AVX512_ICL, AVX512_SPR): disabled in portable mode.
NUMPY_BEYOND_AVX2 = ("X86_V4", "AVX512_ICL", "AVX512_SPR")

#: What portable mode sets, overriding whatever the environment had.
PORTABLE: Mapping[str, str] = {
    MODE_VARIABLE: "portable",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "NPY_DISABLE_CPU_FEATURES": " ".join(NUMPY_BEYOND_AVX2),
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

#: CPU flags (``/proc/cpuinfo``) portable mode needs: its kernels are AVX2 with FMA.
PORTABLE_FLAGS = ("avx2", "fma")
#: CPU flags recorded with a run: the instruction sets the libraries choose between.
RECORDED_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")


def variables(mode: Mode) -> dict[str, str]:
    """The variables that put a new process in ``mode`` (what a Ray task's runtime environment
    sets); in native mode MKL's setting comes from :func:`settle_native_default`."""
    return dict(PORTABLE) if mode == "portable" else {MODE_VARIABLE: "native"}


def environment(mode: Mode, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment a process of ``mode`` starts with: ``base`` (default ``os.environ``)
    with the mode's settings; for native, the portable pins taken out again."""
    env = dict(os.environ if base is None else base)
    if mode == "portable":
        env.update(PORTABLE)
        return env
    for key, value in PORTABLE.items():
        if env.get(key) == value:
            del env[key]
    env[MODE_VARIABLE] = "native"
    env.setdefault("MKL_CBWR", NATIVE_MKL)
    return env


def settle_native_default() -> None:
    """In a process that chose nothing: MKL's reproducible setting for native mode. Called when
    the package is imported; MKL reads the variable at its first call, so it takes effect when
    ``gppo`` is imported before torch computes anything."""
    if os.environ.get(MODE_VARIABLE, "native") == "native":
        os.environ.setdefault("MKL_CBWR", NATIVE_MKL)


def _mode_named() -> Mode:
    named = os.environ.get(MODE_VARIABLE, "native")
    if named not in MODES:
        raise UsageError(f"{MODE_VARIABLE}={named!r}: the arithmetic is one of {', '.join(MODES)}")
    return named  # type: ignore[return-value]  # checked against MODES just above


def unpinned() -> list[str]:
    """What in this process does not run as portable mode pins it (empty when all does): an
    environment variable not set to its pin, or a library already loaded with other kernels."""
    problems = [
        f"{key}={os.environ.get(key)!r} (portable: {value!r})"
        for key, value in PORTABLE.items()
        if os.environ.get(key) != value
    ]
    if "numpy" in sys.modules:
        # NumPy 2's table of the features its dispatch may use (False once disabled).
        from numpy._core._multiarray_umath import (  # type: ignore[import-not-found]  # no stubs
            __cpu_features__,
        )

        wide = [f for f in NUMPY_BEYOND_AVX2 if __cpu_features__.get(f)]
        if wide:
            problems.append(f"NumPy was loaded with {', '.join(wide)} enabled")
    if "torch" in sys.modules:
        import torch

        capability = torch.backends.cpu.get_cpu_capability()
        if capability != "AVX2":
            problems.append(f"torch runs its {capability} kernels (portable: AVX2)")
    return problems


def _runs_in(mode: Mode) -> bool:
    return _mode_named() == mode and (mode == "native" or not unpinned())


def current() -> Mode:
    """The mode this process computes in, from :data:`MODE_VARIABLE`.

    Raises:
        UsageError: the variable names no mode, or names ``portable`` in a process where a
            pin did not take effect (:func:`unpinned`).
    """
    mode = _mode_named()
    if mode == "portable":
        problems = unpinned()
        if problems:
            raise UsageError(
                f"{MODE_VARIABLE}=portable, but not every library is pinned: "
                + "; ".join(problems)
                + " (set the mode before Python starts, or call gppo.arithmetic.apply first)"
            )
    return mode


def _cpuinfo(field: str) -> str | None:
    """The first CPU's ``field`` in ``/proc/cpuinfo`` (``None`` where there is no such file or
    field)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        if line.startswith(field):
            return line.partition(":")[2].strip()
    return None


def cpu_flags() -> set[str]:
    """This CPU's flags from ``/proc/cpuinfo`` (empty where there is no such file)."""
    return set((_cpuinfo("flags") or "").split())


def cpu_model() -> str:
    """This CPU's model name (``/proc/cpuinfo``; the platform's processor string elsewhere)."""
    return _cpuinfo("model name") or platform.processor() or platform.machine() or "unknown"


def check_supported(mode: Mode) -> None:
    """Refuse portable mode on a CPU that cannot run its kernels.

    Raises:
        UsageError: not an x86-64 CPU, or one without AVX2 and FMA.
    """
    if mode != "portable":
        return
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64"):
        raise UsageError(
            f"arithmetic portable pins x86-64 kernels (AVX2 with FMA); this machine is {machine}"
        )
    flags = cpu_flags()
    missing = [f for f in PORTABLE_FLAGS if flags and f not in flags]
    if missing:
        raise UsageError(
            f"arithmetic portable needs AVX2 with FMA (x86-64-v3); this CPU ({cpu_model()}) "
            f"lacks {', '.join(missing)}"
        )


def apply(mode: Mode) -> None:
    """Put this Python process in ``mode``; for a program that imports ``gppo.arithmetic``
    before NumPy and torch (``import gppo.arithmetic; gppo.arithmetic.apply("portable")``).

    Raises:
        UsageError: portable asked for once NumPy or torch is loaded with other kernels (the
            pins cannot take effect any more), or on a CPU that cannot run it.
    """
    check_supported(mode)
    if _runs_in(mode):
        return
    loaded = [name for name in ("numpy", "torch") if name in sys.modules]
    if loaded:
        raise UsageError(
            f"arithmetic {mode} must be chosen before {' and '.join(loaded)} is imported "
            "(its kernels are picked when it loads): call gppo.arithmetic.apply first"
        )
    env = environment(mode)
    os.environ.clear()
    os.environ.update(env)


def enter(mode: Mode, may_restart: bool) -> None:
    """Make sure this process computes in ``mode``: return if it does; else, when
    ``may_restart`` (a command-line process that has done nothing yet), replace the process
    by the same command with the mode's environment, so that every library loads pinned.

    Raises:
        UsageError: the process is in another mode and may not restart, or the CPU cannot run
            ``mode``.
    """
    check_supported(mode)
    if _runs_in(mode):
        return
    if os.environ.get(RESTARTED_VARIABLE) == mode:  # restarted once already: never loop
        raise UsageError(
            f"arithmetic {mode}: restarted with its settings, but not every library took them: "
            + "; ".join(unpinned())
        )
    if not may_restart:
        raise UsageError(
            f"arithmetic {mode} asked for, but this process computes in {_mode_named()} "
            f"arithmetic: start it with {MODE_VARIABLE}={mode} set, or call "
            "gppo.arithmetic.apply before importing torch"
        )
    sys.stdout.flush()
    sys.stderr.flush()
    argv = [sys.executable, *sys.orig_argv[1:]]
    os.execve(sys.executable, argv, {**environment(mode), RESTARTED_VARIABLE: mode})


def require(mode: Mode) -> None:
    """Refuse to compute a run of ``mode`` in a process of another mode.

    Raises:
        UsageError: says which mode the run asked for and which the process has.
    """
    have = current()
    if have != mode:
        raise UsageError(
            f"this run asks for arithmetic {mode}, but its process computes in {have} "
            f"arithmetic ({MODE_VARIABLE}={os.environ.get(MODE_VARIABLE, 'unset')})"
        )


def describe() -> dict[str, str]:
    """What decided this process's kernels, as a run records it: the mode (with what is not
    pinned, if anything), torch's kernel build, MKL's and oneDNN's settings, NumPy's disabled
    features, torch's threads, the CPU's model and the flags the libraries choose by, and the
    C library."""
    import torch

    flags = cpu_flags()
    named = _mode_named()
    return {
        "mode": named if _runs_in(named) else f"{named} (not pinned: {'; '.join(unpinned())})",
        "aten": torch.backends.cpu.get_cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR", "unset"),
        "onednn_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "unset"),
        "numpy_disabled": os.environ.get("NPY_DISABLE_CPU_FEATURES", "") or "none",
        "threads": str(torch.get_num_threads()),
        "cpu": cpu_model(),
        # MuJoCo calls glibc's exp, sin, pow...: their rounding is the C library's.
        "libc": " ".join(platform.libc_ver()) or "unknown",
        "cpu_flags": " ".join(f for f in RECORDED_FLAGS if f in flags) or "unknown",
    }
