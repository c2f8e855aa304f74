"""GPPO's bfloat16 gradient products against float32: does learning change in outcome?

Trains GPPO twice per task and seed, once with ``gradient_products="float32"`` and once with
``"bfloat16"`` (``gppo.models.matmul_precision``), everything else equal:

- InvertedPendulum-v5, 100k steps, seeds 0-2, with the settings ``benchmarks/learning.py`` uses
  (threshold: every seed's deterministic evaluation >= 900);
- Walker2d-v5, 300k steps, seed 0, the authors' defaults: the two training curves side by side.

Writes one JSON per run (every training episode's end step and return, the final evaluation)
to ``--out`` and a figure of the curves, then prints the summary table.

    python benchmarks/gppo_numerics.py [--out reports/gppo_numerics] [--workers 2]
        [--walker-steps 300000] [--seeds 0 1 2] [--walker-seeds 0]

The table and the figure cover every run file in ``--out``, this invocation's and earlier ones.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET

PENDULUM = {
    "value_hidden": (8,),
    "rollout_steps": 256,
    "epochs": 5,
    "lr": 3e-3,
    "clip_eps": 0.2,
    "gamma": 0.99,
    "gae_lambda": 0.95,
}


def run(job: tuple[str, int, int, str], out: Path) -> dict[str, object]:
    env_id, steps, seed, products = job
    overrides = dict(PENDULUM) if env_id.startswith("InvertedPendulum") else {}
    overrides["gradient_products"] = products
    _, result = train("gppo", EnvSpec(env_id, num_envs=8), seed, Budget(steps), overrides)
    ev = evaluate(
        result.agent, EnvSpec(env_id, num_envs=1), episodes=10, seed=seed + EVAL_SEED_OFFSET
    )
    record = {
        "env": env_id,
        "steps": steps,
        "seed": seed,
        "gradient_products": result.numerics["gradient_products"],
        "episode_ends": np.cumsum(result.episode_lengths).tolist(),
        "episode_returns": result.episode_returns,
        "eval_mean": ev.mean,
        "last10_mean": float(np.mean(result.episode_returns[-10:])),
    }
    name = f"{env_id}_{products}_seed{seed}.json"
    (out / name).write_text(json.dumps(record) + "\n")
    return record


def figure(records: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({str(r["env"]) for r in records})
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        for r in records:
            if r["env"] != env_id:
                continue
            # Summed lengths of the episodes finished so far: about the env step it ended at.
            ends = np.asarray(r["episode_ends"])
            rets = np.asarray(r["episode_returns"], dtype=float)
            window = min(20, len(rets))
            smooth = np.convolve(rets, np.ones(window) / window, mode="valid")
            style = "-" if r["gradient_products"] == "float32" else "--"
            ax.plot(
                ends[window - 1 :], smooth, style, label=f"{r['gradient_products']} s{r['seed']}"
            )
        ax.set(
            title=env_id, xlabel="env steps (episode ends)", ylabel="training return (20-ep mean)"
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("reports/gppo_numerics"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--walker-steps", type=int, default=300_000)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="[] for none")
    parser.add_argument("--walker-seeds", type=int, nargs="*", default=[0], help="[] for none")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    jobs = [
        ("Walker2d-v5", args.walker_steps, s, p)
        for s in args.walker_seeds
        for p in ("float32", "bfloat16")
    ]
    jobs += [
        ("InvertedPendulum-v5", 100_000, s, p) for s in args.seeds for p in ("float32", "bfloat16")
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        records = list(pool.map(run, jobs, [args.out] * len(jobs)))
    records = [json.loads(f.read_text()) for f in sorted(args.out.glob("*.json"))]
    figure(records, args.out / "curves.png")
    print(f"commit {commit}; GPPO, float32 vs bfloat16 gradient products")
    print(f"{'env':22s} {'seed':>4s} {'products':>9s} {'last-10 train':>14s} {'eval (10 ep)':>13s}")
    for r in records:
        print(
            f"{r['env']!s:22s} {r['seed']!s:>4s} {r['gradient_products']!s:>9s} "
            f"{r['last10_mean']:14.1f} {r['eval_mean']:13.1f}"
        )
    pend = [r for r in records if str(r["env"]).startswith("InvertedPendulum")]
    for products in ("float32", "bfloat16"):
        ok = all(float(r["eval_mean"]) >= 900 for r in pend if r["gradient_products"] == products)
        print(f"InvertedPendulum-v5 {products}: every seed >= 900: {ok}")


if __name__ == "__main__":
    main()
