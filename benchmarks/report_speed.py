"""How long ``gppo-study report`` takes on a large grid (the target: under 60 s at 2,000
bootstrap resamples for 3 algorithms x 4 environments x 5 perturbations x 5 seeds).

The store is synthetic but real: a study file of GPPO, PPO and DDPG on InvertedPendulum-v5,
Hopper-v5, Walker2d-v5 and Humanoid-v5, trained under 5 perturbations (nominal, gravity x0.5,
x1.5, Moon, mass x1.2) and evaluated under the same 5, 5 seeds: 300 FINISHED MLflow runs in
a sqlite store carrying what the runner logs (tags, params, final metrics, ``--episodes``
training returns per run, GPPO's four uncertainty histories, ``evaluation.csv`` with 100
episodes per perturbation), built by ``tests/synthetic_study.py``'s ``write_synthetic_study``.
Building it is not timed. Timed: the ``gppo-study report`` console script as a user runs it,
in a fresh process (start-up, imports, reading MLflow, every estimate, table and figure).

``--shape quickstart`` times the quickstart's shape instead (the 3 algorithms on
InvertedPendulum-v5, 3 seeds, evaluated under nominal, x0.5 and x1.5 gravity over 20 episodes,
300 training episodes per run), by default at the final report's 50,000 resamples.

    python benchmarks/report_speed.py [--shape large|quickstart] [--reps N] [--rounds 1]
                                      [--episodes 200] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The synthetic store's builder is a helper of the tests (tests/synthetic_study.py).
sys.path.insert(0, str(ROOT / "tests"))

from synthetic_study import write_synthetic_study  # noqa: E402

ALGORITHMS = ("gppo", "ppo", "ddpg")
PERTURBATIONS = ("nominal", "gravity=0.5", "gravity=1.5", "gravity=moon", "mass=1.2")
#: Each shape's study (write_synthetic_study's arguments) and default resamples.
SHAPES: dict[str, tuple[dict[str, object], int]] = {
    "large": (
        {
            "envs": ("InvertedPendulum-v5", "Hopper-v5", "Walker2d-v5", "Humanoid-v5"),
            "train": PERTURBATIONS,
            "evaluate": PERTURBATIONS,
            "seeds": 5,
            "eval_episodes": 100,
            "curve_points": 20,
        },
        2_000,
    ),
    "quickstart": (
        {
            "envs": ("InvertedPendulum-v5",),
            "evaluate": PERTURBATIONS[:3],
            "seeds": 3,
            "eval_episodes": 20,
            "steps": 50_000,
            "curve_points": 40,
        },
        50_000,
    ),
}
TARGET_S = 60.0


def build(root: Path, shape: str, episodes: int) -> Path:
    """The synthetic study of ``shape`` in ``root``; returns its study file."""
    started = time.perf_counter()
    study = write_synthetic_study(
        root, algorithms=ALGORITHMS, train_episodes=episodes, **SHAPES[shape][0]
    )
    print(f"built the store in {time.perf_counter() - started:.0f}s (not timed): {root}")
    return study


def report(study: Path, out: Path, reps: int) -> float:
    """Wall seconds of one ``gppo-study report`` in a fresh process (its output shown)."""
    script = Path(sys.executable).with_name("gppo-study")
    command = [str(script), "report", str(study), "--reps", str(reps), "--out", str(out)]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    started = time.perf_counter()
    subprocess.run(command, check=True, env=env)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shape", choices=sorted(SHAPES), default="large")
    parser.add_argument("--reps", type=int, help="bootstrap resamples (default per shape)")
    parser.add_argument("--rounds", type=int, default=1, help="timed reports")
    parser.add_argument("--episodes", type=int, help="training episodes per run (200; 300)")
    parser.add_argument("--keep", type=Path, help="build the store here and keep it")
    args = parser.parse_args()
    reps = args.reps or SHAPES[args.shape][1]
    episodes = args.episodes or (200 if args.shape == "large" else 300)
    root = args.keep or Path(tempfile.mkdtemp(prefix="report-speed-"))
    try:
        study = root / "study.yaml"
        if not (root / "out" / "mlflow.db").is_file():
            study = build(root, args.shape, episodes)
        times = [report(study, root / "report", reps) for _ in range(args.rounds)]
        shown = ", ".join(f"{t:.1f}s" for t in times)
        runs = len(ALGORITHMS) * {"large": 100, "quickstart": 3}[args.shape]
        verdict = "under" if min(times) < TARGET_S else "over"
        print(
            f"gppo-study report, {args.shape} ({runs} runs), {reps:,} resamples: {shown} "
            f"({verdict} {TARGET_S:.0f} s)"
        )
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
