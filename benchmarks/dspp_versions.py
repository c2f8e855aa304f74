"""One GPPO training minibatch, timed for two versions of the code side by side.

Each version is a checkout of this repository (e.g. ``git worktree add /tmp/old <commit>``);
the minibatch (512 inputs, forward + backward of the GPPO loss's likelihood and KL terms, M=128,
Q=8, one torch thread) is timed in a fresh process per version and round, alternating, so that
machine noise hits both. A version without ``gradient_products`` runs its only path.

    python benchmarks/dspp_versions.py --old /tmp/old [--new .] [--rounds 3]
        [--tasks walker2d humanoid] [--products float32 bfloat16]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

CHILD = """
import statistics, sys, time, torch
from gppo.models.gp_actor_critic import GPActorCritic
torch.set_num_threads(1); torch.set_flush_denormal(True); torch.manual_seed(0)
obs_dim, act_dim = {"walker2d": (17, 6), "humanoid": (348, 17)}[sys.argv[1]]
model = GPActorCritic(obs_dim, act_dim, "separate", (act_dim,), (act_dim,), 128, 8,
                      "mean_field", 1e-2)
if sys.argv[2] != "-" and hasattr(model, "set_gradient_products"):
    model.set_gradient_products(sys.argv[2])
obs, actions, targets = torch.randn(512, obs_dim), torch.randn(512, act_dim), torch.randn(512)
def step():
    model.zero_grad()
    pol, val = model.both(model.factorise(), obs)
    loss = pol.log_prob(actions).mean() + val.log_prob(targets.unsqueeze(-1)).mean()
    (-(loss - 0.5 * model.kl_divergence() / 2288)).backward()
step()
times = []
for _ in range(7):
    t0 = time.perf_counter(); step(); times.append(time.perf_counter() - t0)
print(statistics.median(times))
"""


def time_version(root: Path, task: str, products: str) -> float:
    env = os.environ | {"PYTHONPATH": str(root.resolve())}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, task, products],
        capture_output=True,
        text=True,
        check=True,
        env=env,
        # ``python -c`` puts the working directory first on sys.path: run in the version's own
        # checkout, or every version imports the caller's.
        cwd=root,
    )
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--old", type=Path, required=True, help="checkout of the old version")
    parser.add_argument("--new", type=Path, default=Path("."))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--tasks", nargs="+", default=["walker2d", "humanoid"])
    parser.add_argument("--products", nargs="+", default=["float32", "bfloat16"])
    args = parser.parse_args()
    for task in args.tasks:
        times: dict[str, list[float]] = {"old": []} | {f"new {p}": [] for p in args.products}
        for _ in range(args.rounds):
            times["old"].append(time_version(args.old, task, "-"))
            for p in args.products:
                times[f"new {p}"].append(time_version(args.new, task, p))
        old = statistics.median(times["old"])
        cells = [f"old {old * 1e3:6.1f} ms"]
        for p in args.products:
            new = statistics.median(times[f"new {p}"])
            cells.append(f"new {p} {new * 1e3:6.1f} ms ({new / old:4.2f} of old)")
        print(
            f"{task}, minibatch 512 fwd+bwd, median of {args.rounds} rounds: " + "   ".join(cells)
        )


if __name__ == "__main__":
    main()
