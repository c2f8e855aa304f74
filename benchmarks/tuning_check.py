"""Does a tuned configuration hold up on seeds the search never saw?

Trains the tuning's starting configuration (the study's own overrides) and the exported best
one (``gppo-study tune ... --export``) side by side on held-out seeds, at the tuning's budget,
and prints each seed's final evaluation return and the means::

    gppo-study tune studies/tuning.yaml --export runs/tuning/ppo-tuned.yaml
    python benchmarks/tuning_check.py studies/tuning.yaml runs/tuning/ppo-tuned.yaml --seeds 100-109
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gppo.algorithms import train
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.evaluation import evaluate
from gppo.run_core import EVAL_SEED_OFFSET
from gppo.spec.algorithm_entry import read_overrides
from gppo.spec.study_spec import load_study
from gppo.tuning.job import tuning_job


def seeds_of(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study")
    parser.add_argument("exported")
    parser.add_argument("--seeds", default="100-104", help="held-out seeds, e.g. 100-109")
    args = parser.parse_args()
    job = tuning_job(load_study(args.study))
    tuned = {**job.base, **read_overrides(Path(args.exported), job.tuning.algorithm)}
    configs = {"start (study overrides)": dict(job.base), "tuned (exported)": tuned}
    env = EnvSpec(job.tuning.env, parse_perturbation(job.tuning.perturbation), job.num_envs)
    print(
        f"{job.tuning.algorithm} on {job.tuning.env}, {job.tuning.budget} per seed, "
        f"final evaluation {job.evaluation.episodes} episodes on {list(job.tuning.evaluate)}"
    )
    results: dict[str, list[float]] = {name: [] for name in configs}
    for seed in seeds_of(args.seeds):
        line = [f"seed {seed:4d}"]
        for name, overrides in configs.items():  # alternated: the machine's noise hits both
            _, result = train(job.tuning.algorithm, env, seed, job.tuning.budget, overrides)
            value = float(
                np.mean(
                    [
                        evaluate(
                            result.agent,
                            EnvSpec(env.env_id, parse_perturbation(t), env.num_envs),
                            job.evaluation.episodes,
                            job.evaluation.action_modes[0],
                            seed=seed + EVAL_SEED_OFFSET,
                        ).mean
                        for t in job.tuning.evaluate
                    ]
                )
            )
            results[name].append(value)
            line.append(f"{name}: {value:8.1f}")
        print("  ".join(line), flush=True)
    for name, values in results.items():
        v = np.asarray(values)
        print(
            f"{name:24s} mean {v.mean():8.1f}  median {np.median(v):8.1f}  "
            f"min {v.min():8.1f}  max {v.max():8.1f}  (n={len(v)})"
        )


if __name__ == "__main__":
    main()
