"""Learning quality on the quick tasks: PPO on InvertedPendulum-v5, DDPG on Pendulum-v1.

Each algorithm trains with its default hyperparameters for several seeds; the final agent is
evaluated deterministically. Printed per seed: the mean of the last 10 training episodes and the
evaluation mean; then whether every seed cleared the documented threshold:

- InvertedPendulum-v5: 1000 is the maximum return (the pole never falls); threshold 900.
- Pendulum-v1: about -200 counts as solved (rl-zoo3 reports about -150 for DDPG at 20k steps);
  threshold -200.

    python benchmarks/learning.py [--seeds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.evaluation import evaluate


@dataclass(frozen=True)
class Task:
    algorithm: str
    env_id: str
    steps: int
    threshold: float


TASKS = (
    Task("ppo", "InvertedPendulum-v5", 100_000, 900.0),
    Task("ddpg", "Pendulum-v1", 30_000, -200.0),
)


def run(task: Task, seed: int) -> tuple[Task, int, float, float]:
    env = EnvSpec(task.env_id, num_envs=8 if task.algorithm == "ppo" else 1)
    _, result = train(task.algorithm, env, seed, Budget(task.steps))
    last10 = float(np.mean(result.episode_returns[-10:]))
    ev = evaluate(result.agent, env, episodes=20, seed=seed + 10_000)
    return task, seed, last10, ev.mean


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    jobs = [(t, s) for t in TASKS for s in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run, *zip(*jobs, strict=True)))
    for task in TASKS:
        rows = [r for r in results if r[0] == task]
        evals = [r[3] for r in rows]
        print(f"{task.algorithm} {task.env_id} {task.steps:,} steps, threshold {task.threshold:g}")
        for _, seed, last10, ev in rows:
            print(f"  seed {seed}: last 10 training episodes {last10:8.1f}   evaluation (20 ep.) {ev:8.1f}")
        ok = all(e >= task.threshold for e in evals)
        print(f"  evaluation mean over seeds {np.mean(evals):.1f}; all seeds >= threshold: {ok}")


if __name__ == "__main__":
    main()
