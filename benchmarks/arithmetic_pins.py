"""Which of portable arithmetic's pins change results on this machine: the portable reference
runs (PPO, GPPO and DDPG on Hopper-v5, ``tests/portable_reference.py``) trained with every pin
set by hand in native mode, then with one pin at a time left at what this CPU would choose.

A row whose runs equal the all-pins runs bit for bit is a pin that this CPU's own choice
happens to meet (or that no kernel of these runs reaches); a row that differs is a library
whose kernel choice decides the digits here. One machine can only show what varies with the
choices it offers: a pin that changes nothing here may still matter on another CPU.

    python benchmarks/arithmetic_pins.py [--only ppo,gppo,ddpg]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from portable_reference import RUNS, first_difference, train_one

from gppo import arithmetic

#: Each pin, and what this process would do without it (the variables it drops or sets).
LEFT_OUT: dict[str, dict[str, str | None]] = {
    "ATen AVX2 (torch's own kernels, random generators)": {"ATEN_CPU_CAPABILITY": None},
    "ATen at its DEFAULT build instead": {"ATEN_CPU_CAPABILITY": "default"},
    "MKL COMPATIBLE (-> AUTO)": {"MKL_CBWR": "AUTO"},
    "oneDNN AVX2": {"ONEDNN_MAX_CPU_ISA": None},
    "NumPy without AVX-512 loops": {"NPY_DISABLE_CPU_FEATURES": None},
    "one OpenMP/MKL thread (-> 2)": {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"},
}


def pinned_env(changes: dict[str, str | None]) -> dict[str, str]:
    """Native mode with portable's pins set by hand, then ``changes`` applied."""
    keys = (*arithmetic.PORTABLE, arithmetic.MODE_VARIABLE)
    env = {k: v for k, v in os.environ.items() if k not in keys}
    env |= {k: v for k, v in arithmetic.PORTABLE.items() if k != arithmetic.MODE_VARIABLE}
    for key, value in changes.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(RUNS))
    algos = parser.parse_args().only.split(",")
    flags = sorted(arithmetic.cpu_flags() & set(arithmetic.RECORDED_FLAGS))
    print(f"CPU: {arithmetic.cpu_model()} ({' '.join(flags)})")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        base = {a: train_one(a, root / "all" / a, pinned_env({}), "native") for a in algos}
        portable = {a: train_one(a, root / "portable" / a) for a in algos}
        same = first_difference(portable, base)
        print(f"{'all pins by hand, native mode':52s} vs portable mode: {same or 'identical'}")
        for i, (what, changes) in enumerate(LEFT_OUT.items()):
            runs = {
                a: train_one(a, root / str(i) / a, pinned_env(changes), "native") for a in algos
            }
            print(f"{'left out: ' + what:52s} {first_difference(runs, base) or 'identical'}")


if __name__ == "__main__":
    main()
