"""GPPO speed: our DSPP against GPyTorch's, float32 against bfloat16 gradient products, and
GPPO against PPO end to end, side by side in one process.

Sizes (the ``separate`` architecture, M=128 inducing points, Q=8 sigma points, hidden width =
action dimension, as the authors' defaults):

- Walker2d-v5: actor 17 -> 6 -> 6, value 17 -> 6 -> 1;
- Humanoid-v5: actor 348 -> 17 -> 17, value 348 -> 17 -> 1.

Measured, alternating the contenders so that machine noise hits all of them:

1. one training minibatch of 512, forward + backward of the same loss (the two mixture
   log-likelihoods and the KL; GPyTorch's DeepPredictiveLogLikelihood), for GPyTorch 1.15,
   ours with ``gradient_products="float32"`` and ours with ``"bfloat16"``;
2. one action for 8 parallel envs from the cached rollout policy (Walker2d sizes);
3. end-to-end training throughput (env-steps/s) on each task: PPO with its defaults, PPO with
   its KL stop off (``target_kl=None``), GPPO with ``gradient_products`` auto and float32;
4. ``gppo-study train`` wall time for the same Walker2d-v5 budget, PPO and GPPO, as a user
   runs it (a subprocess; it also evaluates for ``--eval-episodes 1``).

    python benchmarks/gppo_speed.py [--threads 1] [--reps 5] [--tasks walker2d,humanoid]
        [--walker-steps 9152] [--humanoid-steps 4576] [--no-cli]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import torch

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.gp_policy import GPPolicy
from gppo.models.matmul_precision import has_bf16_matrix_units
from gppo.models.reference import ReferenceActorCritic

M, Q, BATCH = 128, 8, 512
TASKS = {"walker2d": ("Walker2d-v5", 17, 6), "humanoid": ("Humanoid-v5", 348, 17)}


def timed(fn: Callable[[], object], reps: int) -> float:
    """Median seconds of ``fn`` over ``reps`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved(fns: dict[str, Callable[[], object]], reps: int) -> dict[str, float]:
    """Median seconds of each of ``fns``, calling them in turn ``reps`` times."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def minibatch(obs_dim: int, act_dim: int, reps: int) -> dict[str, float]:
    torch.manual_seed(0)
    model = GPActorCritic(
        obs_dim, act_dim, "separate", (act_dim,), (act_dim,), M, Q, "mean_field", 1e-2
    )
    ref = ReferenceActorCritic(model)
    obs, actions = torch.randn(BATCH, obs_dim), torch.randn(BATCH, act_dim)
    targets = torch.randn(BATCH)

    def ours(products: str) -> Callable[[], None]:
        def step() -> None:
            model.set_gradient_products(products)  # type: ignore[arg-type]
            model.zero_grad()
            pol, val = model.both(model.factorise(), obs)
            loss = (
                pol.log_prob(actions).mean()
                + val.log_prob(targets.unsqueeze(-1)).mean()
                - 0.5 * model.kl_divergence() / 2288
            )
            (-loss).backward()

        return step

    def ref_step() -> None:
        ref.zero_grad()
        ref.train()
        (-ref.loss(obs, actions, targets, 2288, 0.5)).backward()

    fns = {"gpytorch": ref_step, "float32": ours("float32"), "bfloat16": ours("bfloat16")}
    return interleaved(fns, reps)


def action(reps: int) -> float:
    torch.manual_seed(0)
    _, obs_dim, act_dim = TASKS["walker2d"]
    model = GPActorCritic(
        obs_dim, act_dim, "separate", (act_dim,), (act_dim,), M, Q, "mean_field", 1e-2
    )
    policy = GPPolicy(model)
    obs8, gen = torch.randn(8, obs_dim), torch.Generator().manual_seed(0)
    return timed(lambda: policy.act(obs8, "sampled", gen), 200 * reps)


def end_to_end(env_id: str, steps: int) -> dict[str, float]:
    env = EnvSpec(env_id, num_envs=8)
    runs: dict[str, tuple[str, dict[str, object]]] = {
        "PPO": ("ppo", {}),
        "PPO, no KL stop": ("ppo", {"target_kl": None}),
        "GPPO (auto)": ("gppo", {}),
        "GPPO (float32)": ("gppo", {"gradient_products": "float32"}),
    }
    rates = {}
    for name, (algo, overrides) in runs.items():
        t0 = time.perf_counter()
        train(algo, env, 0, Budget(steps), overrides)
        rates[name] = steps / (time.perf_counter() - t0)
    return rates


def cli_wall(algo: str, steps: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "gppo.cli", "train", "--algo", algo, "--env", "Walker2d-v5",
             "--steps", str(steps), "--eval-episodes", "1", "--checkpoint-every", "0",
             "--out", out],
            check=True,
            capture_output=True,
        )  # fmt: skip
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--tasks", default="walker2d,humanoid")
    parser.add_argument("--walker-steps", type=int, default=8 * 286 * 4)
    parser.add_argument("--humanoid-steps", type=int, default=8 * 286 * 2)
    parser.add_argument("--no-cli", action="store_true", help="skip the gppo-study train timing")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    tasks = [t for t in args.tasks.split(",") if t]
    print(
        f"M={M}, Q={Q}, {args.threads} torch thread(s), median of {args.reps}; "
        f"bfloat16 matrix units: {has_bf16_matrix_units()}"
    )
    for task in tasks:
        env_id, obs_dim, act_dim = TASKS[task]
        t = minibatch(obs_dim, act_dim, args.reps)
        print(
            f"{env_id} sizes, minibatch {BATCH} fwd+bwd: GPyTorch {t['gpytorch'] * 1e3:7.1f} ms"
            f"   ours float32 {t['float32'] * 1e3:6.1f} ms   ours bfloat16 "
            f"{t['bfloat16'] * 1e3:6.1f} ms   GPyTorch/ours {t['gpytorch'] / t['float32']:4.1f}x"
            f" / {t['gpytorch'] / t['bfloat16']:4.1f}x"
        )
    print(f"one action, 8 envs, Walker2d-v5 sizes: ours {action(args.reps) * 1e3:6.3f} ms")
    for task in tasks:
        env_id = TASKS[task][0]
        steps = args.walker_steps if task == "walker2d" else args.humanoid_steps
        rates = end_to_end(env_id, steps)
        cells = "   ".join(f"{name} {rate:6.0f}" for name, rate in rates.items())
        print(f"end to end, {env_id}, 8 envs, {steps} steps, env-steps/s: {cells}")
        ppo, ppo_nokl = rates["PPO"], rates["PPO, no KL stop"]
        for gppo in ("GPPO (auto)", "GPPO (float32)"):
            print(
                f"    {gppo}/PPO {rates[gppo] / ppo:5.3f}   "
                f"{gppo}/PPO-no-KL-stop {rates[gppo] / ppo_nokl:5.3f}"
            )
    if not args.no_cli:
        walls = {algo: cli_wall(algo, args.walker_steps) for algo in ("ppo", "gppo")}
        print(
            f"gppo-study train, Walker2d-v5, {args.walker_steps} steps: PPO {walls['ppo']:5.1f} s"
            f"   GPPO {walls['gppo']:5.1f} s   ratio {walls['gppo'] / walls['ppo']:4.1f}"
        )


if __name__ == "__main__":
    main()
