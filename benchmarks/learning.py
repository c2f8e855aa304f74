"""Learning quality on the quick tasks: PPO and GPPO on InvertedPendulum-v5, DDPG on Pendulum-v1.

PPO and DDPG train with their default hyperparameters. GPPO's defaults are the authors'
Walker2d settings; on InvertedPendulum (one action dimension) it uses the settings that were
found to work there (docs/design.md): a value DSPP of hidden width 8 (width 1 is a bottleneck),
rollouts of 256 steps, 5 epochs, lr 3e-3, clip 0.2, gamma 0.99, lambda 0.95. Each runs several
seeds; the final agent is evaluated deterministically. Printed per seed: the mean of the last 10
training episodes and the evaluation mean; then whether every seed cleared the documented threshold:

- InvertedPendulum-v5: 1000 is the maximum return (the pole never falls); threshold 900.
- Pendulum-v1: about -200 counts as solved (rl-zoo3 reports about -150 for DDPG at 20k steps);
  threshold -200.

    python benchmarks/learning.py [--seeds 3] [--workers 2] [--algorithms ppo gppo ddpg]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET


@dataclass(frozen=True)
class Task:
    algorithm: str
    env_id: str
    steps: int
    threshold: float
    overrides: tuple[tuple[str, object], ...] = ()


GPPO_PENDULUM = (
    ("value_hidden", (8,)),
    ("rollout_steps", 256),
    ("epochs", 5),
    ("lr", 3e-3),
    ("clip_eps", 0.2),
    ("gamma", 0.99),
    ("gae_lambda", 0.95),
)
TASKS = (
    Task("ppo", "InvertedPendulum-v5", 100_000, 900.0),
    Task("gppo", "InvertedPendulum-v5", 100_000, 900.0, GPPO_PENDULUM),
    Task("ddpg", "Pendulum-v1", 30_000, -200.0),
)


def run(task: Task, seed: int) -> tuple[Task, int, float, float]:
    env = EnvSpec(task.env_id, num_envs=1 if task.algorithm == "ddpg" else 8)
    _, result = train(task.algorithm, env, seed, Budget(task.steps), dict(task.overrides))
    last10 = float(np.mean(result.episode_returns[-10:]))
    ev = evaluate(result.agent, env, episodes=20, seed=seed + EVAL_SEED_OFFSET)
    return task, seed, last10, ev.mean


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--algorithms", nargs="+", default=[t.algorithm for t in TASKS], help="a subset to run"
    )
    args = parser.parse_args()
    tasks = [t for t in TASKS if t.algorithm in args.algorithms]
    jobs = [(t, s) for t in tasks for s in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run, *zip(*jobs, strict=True)))
    for task in tasks:
        rows = [r for r in results if r[0] == task]
        evals = [r[3] for r in rows]
        print(f"{task.algorithm} {task.env_id} {task.steps:,} steps, threshold {task.threshold:g}")
        for _, seed, last10, ev in rows:
            print(
                f"  seed {seed}: last 10 training episodes {last10:8.1f}   "
                f"evaluation (20 ep.) {ev:8.1f}"
            )
        ok = all(e >= task.threshold for e in evals)
        print(f"  evaluation mean over seeds {np.mean(evals):.1f}; all seeds >= threshold: {ok}")


if __name__ == "__main__":
    main()
