"""What each arithmetic mode costs: training speed of PPO, GPPO and DDPG on Walker2d-v5 in
native arithmetic (MKL_CBWR=AUTO), in portable arithmetic, with MKL outside its reproducible
mode (how every run computed before the modes existed) and in it with STRICT as well
(MKL_CBWR=AUTO,STRICT), side by side.

Each measurement is a fresh Python process (a mode is fixed before torch loads) training one
algorithm at its defaults on one torch thread; the variants alternate within each round, for
``--rounds`` rounds, so that machine noise hits all of them. Reported: env-steps per second of
the process's CPU time (one thread, so its whole work; less sensitive than wall time to other
tenants of a shared machine), best of the rounds (noise only ever slows a run down), and the
ratio to native; wall-time rates are kept in ``--out``.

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
VARIANTS = ("native", "portable", "mkl-unpinned", "mkl-strict")

#: The child: put the process in its variant, then train and print env-steps/s.
CHILD = """
import json, sys, time
variant, algo, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
overrides = json.loads(sys.argv[4])
if variant == "mkl-unpinned":  # MKL initialised before gppo sets MKL_CBWR: no CNR mode
    import torch
    torch.ones(64, 64) @ torch.ones(64, 64)
if variant == "mkl-strict":  # CNR mode with STRICT
    import os
    os.environ["MKL_CBWR"] = "AUTO,STRICT"
import gppo.arithmetic as arithmetic
if variant == "portable":
    arithmetic.apply("portable")
from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.algorithms.registry import get_algorithm
env = EnvSpec(sys.argv[5], num_envs=get_algorithm(algo).default_num_envs)
t0, c0 = time.perf_counter(), time.process_time()
train(algo, env, 0, Budget(steps), overrides, threads=1)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({"sps": steps / cpu, "wall_sps": steps / wall, **arithmetic.describe()}))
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
    walls: dict[str, dict[str, list[float]]] = {a: {v: [] for v in VARIANTS} for a in algos}
    described: dict[str, object] = {}
    started = time.perf_counter()
    for r in range(args.rounds):
        for algo in algos:
            for variant in VARIANTS:
                result = measure(variant, algo)
                rates[algo][variant].append(float(result["sps"]))  # type: ignore[arg-type]
                walls[algo][variant].append(float(result["wall_sps"]))  # type: ignore[arg-type]
                described[variant] = {k: v for k, v in result.items() if "sps" not in k}
                print(
                    f"round {r + 1} {algo:5s} {variant:13s} {result['sps']:8.0f} env-steps/CPU s"
                    f" {result['wall_sps']:8.0f} env-steps/wall s"
                )
    took = time.perf_counter() - started
    print(f"\n{ENV}, one torch thread, env-steps per CPU second, best of {args.rounds} rounds")
    print(f"({took:.0f} s in all)")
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
                {
                    "env": ENV,
                    "steps": STEPS,
                    "rates": rates,
                    "wall_rates": walls,
                    "described": described,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
