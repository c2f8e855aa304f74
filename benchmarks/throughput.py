"""Training throughput: our PPO and DDPG against Stable-Baselines3's, side by side.

Both sides train on Walker2d-v5 at identical settings (same parallel envs, rollout length,
epochs, minibatch size, network sizes, replay batch and update ratio), one torch thread each,
alternating ours/SB3 for ``--reps`` rounds in this one process so that machine noise hits both.
Reported: env-steps/s (median over rounds) and the ratio ours/SB3, plus the env alone
(random actions through the same vector env) as the ceiling.

    python benchmarks/throughput.py [--reps 3] [--ppo-steps 16384] [--ddpg-steps 5000]
                                    [--only ppo|ddpg] [--update-matmuls float32|bfloat16]

Differences that remain, all of which cost *us* time: our PPO also normalises observations and
value targets (SB3's PPO does neither without VecNormalize).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec, make_vector_env

ENV = "Walker2d-v5"
PPO = {
    "num_envs": 8,
    "n_steps": 256,
    "batch": 64,
    "epochs": 10,
    "hidden": [64, 64],
    "gamma": 0.99,
    "lam": 0.95,
    "lr": 3e-4,
}
DDPG = {
    "batch": 256,
    "hidden": [256, 256],
    "learning_starts": 1000,
    "every": 50,
    "gamma": 0.99,
    "rho": 0.995,
    "lr": 1e-3,
    "noise": 0.1,
}


def ours_ppo(steps: int) -> None:
    overrides = {
        "rollout_steps": PPO["n_steps"],
        "minibatch_size": PPO["batch"],
        "epochs": PPO["epochs"],
        "hidden": PPO["hidden"],
        "target_kl": None,
        "gamma": PPO["gamma"],
        "gae_lambda": PPO["lam"],
        "policy_lr": PPO["lr"],
        "value_lr": PPO["lr"],
    }
    train("ppo", EnvSpec(ENV, num_envs=PPO["num_envs"]), 0, Budget(steps), overrides)


def sb3_ppo(steps: int) -> None:
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = make_vec_env(ENV, n_envs=PPO["num_envs"], vec_env_cls=DummyVecEnv, seed=0)
    model = SB3PPO(
        "MlpPolicy",
        env,
        n_steps=PPO["n_steps"],
        batch_size=PPO["batch"],
        n_epochs=PPO["epochs"],
        gamma=PPO["gamma"],
        gae_lambda=PPO["lam"],
        learning_rate=PPO["lr"],
        target_kl=None,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": {"pi": PPO["hidden"], "vf": PPO["hidden"]}},
    )
    model.learn(steps)


def ours_ddpg(steps: int, update_matmuls: str = "float32") -> None:
    overrides = {
        "update_matmuls": update_matmuls,
        "batch_size": DDPG["batch"],
        "hidden": DDPG["hidden"],
        "start_steps": DDPG["learning_starts"],
        "update_after": DDPG["learning_starts"],
        "update_every": DDPG["every"],
        "gamma": DDPG["gamma"],
        "polyak": DDPG["rho"],
        "policy_lr": DDPG["lr"],
        "q_lr": DDPG["lr"],
        "exploration_noise": DDPG["noise"],
    }
    train("ddpg", EnvSpec(ENV, num_envs=1), 0, Budget(steps), overrides)


def sb3_ddpg(steps: int, every: int = DDPG["every"]) -> None:
    """SB3 at our schedule: ``every`` env steps, then ``every`` gradient steps."""
    import gymnasium as gym
    from stable_baselines3 import DDPG as SB3DDPG
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(ENV)
    noise = NormalActionNoise(np.zeros(6), DDPG["noise"] * np.ones(6))
    model = SB3DDPG(
        "MlpPolicy",
        env,
        batch_size=DDPG["batch"],
        learning_starts=DDPG["learning_starts"],
        train_freq=every,
        gradient_steps=every,
        gamma=DDPG["gamma"],
        tau=1.0 - DDPG["rho"],
        learning_rate=DDPG["lr"],
        action_noise=noise,
        buffer_size=steps,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": DDPG["hidden"]},
    )
    model.learn(steps)


def env_alone(steps: int, num_envs: int) -> None:
    envs = make_vector_env(EnvSpec(ENV, num_envs=num_envs))
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(steps // num_envs):
        envs.step(rng.uniform(-1, 1, size=(num_envs, 6)).astype(np.float32))
    envs.close()


def rate(fn: Callable[[int], None], steps: int) -> float:
    t0 = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--ppo-steps", type=int, default=16384)
    parser.add_argument("--ddpg-steps", type=int, default=5000)
    parser.add_argument("--only", choices=["ppo", "ddpg"], help="measure one algorithm only")
    parser.add_argument(
        "--update-matmuls",
        choices=["float32", "bfloat16"],
        default="float32",
        help="our DDPG's update arithmetic (gppo.models.matmul_precision)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    def ddpg(steps: int) -> None:
        ours_ddpg(steps, args.update_matmuls)

    pairs = {
        "PPO": (ours_ppo, sb3_ppo, args.ppo_steps, PPO["num_envs"]),
        "DDPG": (ddpg, sb3_ddpg, args.ddpg_steps, 1),
        # The same update ratio (one gradient step per env step) on SB3's default schedule:
        # train_freq=1, gradient_steps=1.
        "DDPG (SB3 train_freq=1)": (ddpg, lambda s: sb3_ddpg(s, every=1), args.ddpg_steps, 1),
    }
    print(f"{ENV}, one torch thread, {args.reps} alternating rounds; env-steps/s")
    for name, (ours, theirs, steps, num_envs) in pairs.items():
        if args.only and not name.lower().startswith(args.only):
            continue
        a, b, e = [], [], []
        for _ in range(args.reps):
            a.append(rate(ours, steps))
            b.append(rate(theirs, steps))
            e.append(rate(lambda s, n=num_envs: env_alone(s, n), steps))
        ma, mb, me = statistics.median(a), statistics.median(b), statistics.median(e)
        print(
            f"{name} ours {ma:8.0f}  SB3 {mb:8.0f}  ratio ours/SB3 {ma / mb:5.2f}  "
            f"env alone ({num_envs} envs) {me:8.0f}  ours/env {ma / me:5.2f}"
        )
        print(f"      rounds: ours {[round(x) for x in a]}  SB3 {[round(x) for x in b]}")


if __name__ == "__main__":
    main()
