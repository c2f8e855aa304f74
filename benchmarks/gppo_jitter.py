"""GPPO's jitter in float32 training: how often a factorisation of ``K_zz + jitter I`` fails
and is retried with 10x the jitter, and the uncertainty the GPs report, at each jitter asked.

    python benchmarks/gppo_jitter.py [--steps 16384] [--env Walker2d-v5] [--jitter 1e-4 1e-2]

One GPPO training run per jitter at the defaults otherwise (float32, one thread, seed 0). A
retry is logged by ``gppo.models.dspp`` as a warning; each is counted here.
"""

from __future__ import annotations

import argparse
import logging

from gppo.algorithms import Budget, Progress, train
from gppo.envs import EnvSpec


class Retries(logging.Handler):
    """Counts the DSPP layers' factorisation retries."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "not positive definite" in record.getMessage():
            self.count += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16384)
    parser.add_argument("--env", default="Walker2d-v5")
    parser.add_argument("--jitter", type=float, nargs="+", default=[1e-4, 1e-2])
    args = parser.parse_args()
    for jitter in args.jitter:
        retries = Retries()
        logging.getLogger("gppo.models.dspp").addHandler(retries)
        reports: list[Progress] = []
        _, result = train(
            "gppo", EnvSpec(args.env, num_envs=8), 0, Budget(args.steps), {"jitter": jitter},
            reports.append, threads=1,
        )  # fmt: skip
        logging.getLogger("gppo.models.dspp").removeHandler(retries)
        last = reports[-1].metrics
        shown = {k: round(v, 4) for k, v in last.items() if k.startswith("uncertainty/")}
        print(
            f"jitter {jitter:g}: {result.env_steps} env steps, {len(reports)} updates, "
            f"{retries.count} retried factorisations; last update: {shown}"
        )


if __name__ == "__main__":
    main()
