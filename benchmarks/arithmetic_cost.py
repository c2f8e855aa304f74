"""What each arithmetic mode costs: training speed of PPO, GPPO and DDPG on Walker2d-v5 in
native arithmetic, in portable arithmetic, and with MKL outside its reproducible mode (how
every run computed before the modes existed), side by side.

Each measurement is a fresh Python process (a mode is fixed before torch loads) training one
algorithm at its defaults on one torch thread; the variants alternate within each round, for
``--rounds`` rounds, so that machine noise hits all of them. Reported: env-steps/s per variant
(best of the rounds: the machine's noise only ever slows a run down) and the ratio to native.

    python benchmarks/arithmetic_cost.py [--rounds 2] [--only ppo,gppo,ddpg] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ENV = "Walker2d-v5"
#: Env steps per algorithm (DDPG's random-action phase shortened so that it updates).
STEPS = {"ppo": 16384, "gppo": 4096, "ddpg": 4000}
OVERRIDES = {"ddpg": {"start_steps": 1000, "update_after": 1000}}
VARIANTS = ("native", "portable", "mkl-unpinned")

#: The child: put the process in its variant, then train and print env-steps/s.
CHILD = """
import json, sys, time
variant, algo, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
overrides = json.loads(sys.argv[4])
if variant == "mkl-unpinned":  # MKL initialised before gppo sets MKL_CBWR: no CNR mode
    import torch
    torch.ones(64, 64) @ torch.ones(64, 64)
import gppo.arithmetic as arithmetic
if variant == "portable":
    arithmetic.apply("portable")
from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.algorithms.registry import get_algorithm
env = EnvSpec(sys.argv[5], num_envs=get_algorithm(algo).default_num_envs)
t0 = time.perf_counter()
train(algo, env, 0, Budget(steps), overrides, threads=1)
print(json.dumps({"sps": steps / (time.perf_counter() - t0), **arithmetic.describe()}))
"""


def measure(variant: str, algo: str) -> dict[str, object]:
    done = subprocess.run(
        [
            sys.executable, "-c", CHILD, variant, algo, str(STEPS[algo]),
            json.dumps(OVERRIDES.get(algo, {})), ENV,
        ],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--only", default="ppo,gppo,ddpg")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    algos = args.only.split(",")
    rates: dict[str, dict[str, list[float]]] = {a: {v: [] for v in VARIANTS} for a in algos}
    described: dict[str, object] = {}
    started = time.perf_counter()
    for r in range(args.rounds):
        for algo in algos:
            for variant in VARIANTS:
                result = measure(variant, algo)
                rates[algo][variant].append(float(result["sps"]))  # type: ignore[arg-type]
                described[variant] = {k: v for k, v in result.items() if k != "sps"}
                print(f"round {r + 1} {algo:5s} {variant:13s} {result['sps']:8.0f} env-steps/s")
    took = time.perf_counter() - started
    print(f"\n{ENV}, one torch thread, best of {args.rounds} rounds ({took:.0f} s)")
    print(f"{'':6s}" + "".join(f"{v:>16s}" for v in VARIANTS) + "   portable/native")
    for algo in algos:
        best = {v: max(rates[algo][v]) for v in VARIANTS}
        print(
            f"{algo:6s}"
            + "".join(f"{best[v]:16.0f}" for v in VARIANTS)
            + f"   {best['portable'] / best['native']:.3f}"
        )
    if args.out:
        args.out.write_text(
            json.dumps(
                {"env": ENV, "steps": STEPS, "rates": rates, "described": described}, indent=1
            )
        )


if __name__ == "__main__":
    main()
