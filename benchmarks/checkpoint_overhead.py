"""What saving the resumable training state costs, against the training it interrupts.

Each algorithm trains on the task for ``--steps`` env steps with the training state saved to a
temporary folder every ``--every`` env steps (the default interval of ``gppo-study``), the save
timed from the moment the engine hands the state over to the moment the file is renamed into
place (``torch.save``, fsync, rename). Reported per algorithm: the state's size, the median
save, the training time per interval, and their ratio: the overhead at that interval. The
ratio is measured within one run, so a busy machine slows both sides alike.

    python benchmarks/checkpoint_overhead.py [--env Walker2d-v5] [--steps 60000] [--every 20000]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from gppo.algorithms import Budget, Checkpointing, train
from gppo.checkpoint import save_training_state
from gppo.envs import EnvSpec

DEFAULT_INTERVAL = 50_000


def measure(algorithm: str, env_id: str, steps: int, every: int) -> dict[str, float]:
    saves: list[float] = []
    size = 0

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.pt"

        def save(state: dict[str, Any]) -> None:
            nonlocal size
            t0 = time.perf_counter()
            save_training_state(path, state)
            saves.append(time.perf_counter() - t0)
            size = path.stat().st_size

        num_envs = 1 if algorithm == "ddpg" else 8
        t0 = time.perf_counter()
        train(
            algorithm,
            EnvSpec(env_id, num_envs=num_envs),
            0,
            Budget(steps),
            checkpointing=Checkpointing(save, every_steps=every, every_seconds=None),
        )
        total = time.perf_counter() - t0
    per_interval = (total - sum(saves)) / steps * DEFAULT_INTERVAL
    save_s = statistics.median(saves) if saves else float("nan")
    return {
        "saves": len(saves),
        "size_mb": size / 1e6,
        "save_s": save_s,
        "train_s_per_interval": per_interval,
        "overhead": save_s / per_interval,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--every", type=int, default=20_000, help="save interval of this run")
    parser.add_argument("--algorithms", nargs="+", default=["ppo", "gppo", "ddpg"])
    args = parser.parse_args()
    print(
        f"{args.env}, {args.steps:,} steps, a save every {args.every:,}; overhead is one save "
        f"per {DEFAULT_INTERVAL:,} env steps of training (the default interval)"
    )
    header = "| algorithm | saves | state (MB) | one save (s) | training per 50k steps (s) |"
    print(header + " overhead |")
    print("|---|---|---|---|---|---|")
    for algorithm in args.algorithms:
        r = measure(algorithm, args.env, args.steps, args.every)
        print(
            f"| {algorithm} | {r['saves']:.0f} | {r['size_mb']:.1f} | {r['save_s']:.3f} | "
            f"{r['train_s_per_interval']:.0f} | {100 * r['overhead']:.3f}% |",
            flush=True,
        )


if __name__ == "__main__":
    main()
