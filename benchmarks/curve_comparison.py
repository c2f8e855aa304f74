"""One GPPO run trained by two versions of this code, training curves side by side.

Each version is a checkout of this repository (e.g. ``git worktree add /tmp/old <commit>``).
Both train ``gppo-study train --algo gppo`` with the same environment, seed and budget, at the
same time, one process and one torch thread each (so, on a machine with two free cores, under
the same conditions). Their arithmetic differs in rounding only, and rounding differences grow
along a chaotic training run, so the curves are not expected to coincide: the check is that
they learn alike. Written to ``--out``: ``curves.png`` (return against env steps, each
training episode and a 50-episode running mean), ``summary.txt`` (per version: wall time,
episodes, mean return of the last 50 training episodes, final evaluation).

    python benchmarks/curve_comparison.py --old /tmp/old [--new .] [--steps 300000]
        [--env Walker2d-v5] [--seed 0] [--eval-episodes 10] --out DIR
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

WINDOW = 50


def start(root: Path, run_dir: Path, args: argparse.Namespace) -> subprocess.Popen[bytes]:
    command = [
        sys.executable, "-m", "gppo.cli", "train", "--algo", "gppo", "--env", args.env,
        "--steps", str(args.steps), "--seed", str(args.seed),
        "--eval-episodes", str(args.eval_episodes), "--checkpoint-every", "0",
        "--out", str(run_dir),
    ]  # fmt: skip
    env = os.environ | {"PYTHONPATH": str(root)}
    log = (run_dir.parent / f"{run_dir.name}.log").open("wb")
    # In the version's own checkout: the working directory is first on sys.path.
    return subprocess.Popen(command, cwd=root, env=env, stdout=log, stderr=subprocess.STDOUT)


def revision(root: Path) -> str:
    """The checkout's short commit, with ``+changes`` if its tracked files differ from it."""
    git = ["git", "-C", str(root)]
    commit = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    status = subprocess.run(
        [*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    )
    return commit.stdout.strip() + ("+changes" if status.stdout.strip() else "")


def curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(env steps at each episode's end, episode returns)``, episodes in completion order."""
    with (run_dir / "training_episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    returns = np.array([float(r["return"]) for r in rows])
    steps = np.cumsum([int(r["length"]) for r in rows])
    return steps, returns


def final_evaluation(run_dir: Path) -> float:
    with (run_dir / "evaluation.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("variant", "nominal") == "nominal"]
    return float(np.mean([float(r["return"]) for r in rows]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--old", type=Path, required=True)
    parser.add_argument("--new", type=Path, default=Path("."))
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    versions = {"old": args.old.resolve(), "new": args.new.resolve()}
    t0 = time.perf_counter()
    procs = {name: start(root, args.out / name, args) for name, root in versions.items()}
    walls: dict[str, float] = {}
    while procs:
        for name, proc in list(procs.items()):
            if proc.poll() is not None:
                if proc.returncode != 0:
                    sys.exit(f"{name}: gppo-study train failed; see {args.out / name}.log")
                walls[name] = time.perf_counter() - t0
                del procs[name]
        time.sleep(5)
    lines = [
        f"GPPO {args.env}, seed {args.seed}, {args.steps:,} steps, both versions at once, one"
        f" thread each; running mean over {WINDOW} training episodes"
    ]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for (name, root), color in zip(versions.items(), ("tab:gray", "tab:blue"), strict=True):
        run_dir = args.out / name
        steps, returns = curve(run_dir)
        mean = np.convolve(returns, np.ones(WINDOW) / WINDOW, mode="valid")
        label = f"{name} ({revision(root)})"
        ax.plot(steps, returns, ".", color=color, alpha=0.15, markersize=2)
        ax.plot(steps[WINDOW - 1 :], mean, color=color, label=label)
        lines.append(
            f"{label}: wall {walls[name]:.0f} s, {len(returns)} episodes, last {WINDOW} training"
            f" episodes {returns[-WINDOW:].mean():.1f}, final evaluation"
            f" ({args.eval_episodes} ep.) {final_evaluation(run_dir):.1f}"
        )
    ax.set_xlabel("env steps")
    ax.set_ylabel("training episode return")
    ax.set_title(f"GPPO {args.env}: two versions of the code, same seed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=120)
    (args.out / "summary.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
