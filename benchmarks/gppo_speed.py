"""GPPO speed: our marginal-only DSPP against GPyTorch's stock DSPP, side by side.

Walker2d-v5 sizes: actor 17 -> 6 -> 6, value 17 -> 6 -> 1 (the ``separate`` architecture),
M=128 inducing points, Q=8 sigma points, float32. Measured in this one process, alternating:

1. one training minibatch of 512, forward + backward of the same loss (the two mixture
   log-likelihoods and the KL; GPyTorch's DeepPredictiveLogLikelihood);
2. one action for 8 parallel envs: ours from the cached rollout policy (mixture sample), the
   reference from a fresh forward in eval mode;
3. end-to-end training throughput (env-steps/s) of our GPPO and our PPO on Walker2d-v5,
   one torch thread each (the training default), with their default hyperparameters.

    python benchmarks/gppo_speed.py [--threads 2] [--reps 5] [--train-steps 9152]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from gppo.algorithms import Budget, train
from gppo.envs import EnvSpec
from gppo.models.gp_actor_critic import GPActorCritic, GPPolicy
from gppo.models.reference import ReferenceActorCritic

OBS, ACT, HIDDEN, M, Q, BATCH = 17, 6, 6, 128, 8, 512


def timed(fn: Callable[[], object], reps: int) -> float:
    """Median seconds of ``fn`` over ``reps`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--train-steps", type=int, default=8 * 286 * 4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(0)
    model = GPActorCritic(OBS, ACT, "separate", (HIDDEN,), (HIDDEN,), M, Q, "mean_field", 1e-2)
    ref = ReferenceActorCritic(model)
    obs, actions, targets = torch.randn(BATCH, OBS), torch.randn(BATCH, ACT), torch.randn(BATCH)

    def ours_step() -> None:
        model.zero_grad()
        pol, val = model.both(model.factorise(), obs)
        loss = (
            pol.log_prob(actions).mean()
            + val.log_prob(targets.unsqueeze(-1)).mean()
            - 0.5 * model.kl_divergence() / 2288
        )
        (-loss).backward()

    def ref_step() -> None:
        ref.zero_grad()
        ref.train()
        (-ref.loss(obs, actions, targets, 2288, 0.5)).backward()

    policy = GPPolicy(model)
    obs8 = torch.randn(8, OBS)
    gen = torch.Generator().manual_seed(0)

    def ours_act() -> None:
        policy.act(obs8, False, gen)

    @torch.no_grad()
    def ref_act() -> None:
        ref.eval()
        out = ref.policy_likelihood(ref.policy(obs8))
        component = torch.multinomial(ref.policy.quad_weights.exp().expand(8, Q), 1).squeeze(-1)
        out.mean[component, torch.arange(8)] + out.variance[component, torch.arange(8)].sqrt()

    print(
        f"Walker2d sizes (17->6->6 actor, 17->6->1 value, M={M}, Q={Q}), float32, "
        f"{args.threads} torch threads, median of {args.reps}"
    )
    t_ref, t_ours = timed(ref_step, args.reps), timed(ours_step, args.reps)
    print(
        f"training minibatch {BATCH}, fwd+bwd: GPyTorch {t_ref * 1e3:8.1f} ms   ours "
        f"{t_ours * 1e3:7.1f} ms   speed-up {t_ref / t_ours:5.1f}x"
    )
    a_ref, a_ours = timed(ref_act, 50 * args.reps), timed(ours_act, 200 * args.reps)
    print(
        f"one action, 8 envs:              GPyTorch {a_ref * 1e3:8.2f} ms   ours "
        f"{a_ours * 1e3:7.3f} ms   speed-up {a_ref / a_ours:5.1f}x"
    )

    env = EnvSpec("Walker2d-v5", num_envs=8)
    rates = {}
    for name in ("ppo", "gppo"):
        t0 = time.perf_counter()
        train(name, env, 0, Budget(args.train_steps))
        rates[name] = args.train_steps / (time.perf_counter() - t0)
    print(
        f"end to end, Walker2d-v5, 8 envs, 1 thread, {args.train_steps} steps: PPO "
        f"{rates['ppo']:7.0f} env-steps/s   GPPO {rates['gppo']:7.0f}   GPPO/PPO "
        f"{rates['gppo'] / rates['ppo']:5.2f}"
    )


if __name__ == "__main__":
    main()
