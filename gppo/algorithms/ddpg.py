"""Deep Deterministic Policy Gradient (Lillicrap et al. 2016), read top to bottom.

Defaults follow Spinning Up's DDPG: replay buffer of 1M transitions,
target networks by Polyak averaging with rho 0.995, Gaussian exploration noise 0.1, 10k
uniform-random start steps, 256x256 MLPs, Adam 1e-3 for actor and critic. Updates run every
``update_every`` env steps, one gradient step per env step (Spinning Up's schedule).

Exploration noise and random actions live in the canonical action box ``[-1, 1]`` (see
``gppo.agent``), so ``exploration_noise=0.1`` is 0.1 of the half-range of every action dimension.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from contextlib import closing
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from gppo.agent import ActionScaler, Agent
from gppo.algorithms.buffers import ReplayBuffer, ReplayTransitions
from gppo.algorithms.ddpg_config import DDPGConfig
from gppo.algorithms.reporting import report_and_checkpoint
from gppo.algorithms.result import TrainResult
from gppo.algorithms.task import TrainingTask
from gppo.algorithms.training_state import EnvRun, RunParts, start_checkpointer
from gppo.envs.episodes import EpisodeTracker
from gppo.envs.make import final_observations, make_vector_env, space_dims
from gppo.envs.normalization import ObservationNormalizer
from gppo.models.backprop import mlp_backward, mlp_forward
from gppo.models.flat import flatten_parameters
from gppo.models.matmul_precision import products_in
from gppo.models.matmul_precision import resolve as resolve_arithmetic
from gppo.models.mlp import DeterministicActor, QNet


def build_modules(config: DDPGConfig, obs_dim: int, act_dim: int) -> dict[str, nn.Module]:
    """Actor, critic and their target copies (call after seeding torch)."""
    actor = DeterministicActor(obs_dim, act_dim, config.hidden, config.activation)
    critic = QNet(obs_dim, act_dim, config.hidden, config.activation)
    actor_target, critic_target = copy.deepcopy(actor), copy.deepcopy(critic)
    for target in (actor_target, critic_target):
        target.requires_grad_(False)
    return {
        "actor": actor,
        "critic": critic,
        "actor_target": actor_target,
        "critic_target": critic_target,
    }


@torch.no_grad()
def polyak_update(target: Sequence[Tensor], source: Sequence[Tensor], rho: float) -> None:
    """``target <- rho * target + (1 - rho) * source``, in place, for matching tensor lists."""
    torch._foreach_lerp_(list(target), list(source), 1.0 - rho)


@torch.no_grad()
def update_step(
    batch: ReplayTransitions,
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer],
    config: DDPGConfig,
) -> tuple[Tensor, Tensor]:
    """One critic step on the mean-squared Bellman error, then one actor step on ``-Q(s, mu(s))``
    (Spinning Up's DDPG); returns both losses.

    ``batch`` observations are already normalised. Gradients are written out by hand
    (``gppo.models.backprop``; checked against autograd in ``tests/engine/test_backprop.py``): the
    critic's loss ``mean((Q(s, a) - y)^2)`` has ``dL/dQ = 2 (Q - y) / B``; the actor's loss
    ``-mean(Q(s, mu(s)))`` reaches the actor through the critic's gradient with respect to its
    action input and through tanh, and needs no critic weight gradients.
    """
    actor, critic = modules["actor"], modules["critic"]
    actor_target, critic_target = modules["actor_target"], modules["critic_target"]
    assert isinstance(actor, DeterministicActor) and isinstance(critic, QNet)
    assert isinstance(actor_target, DeterministicActor) and isinstance(critic_target, QNet)
    n, obs_dim = batch.obs.shape
    next_actions = torch.tanh(mlp_forward(actor_target.net, batch.next_obs)[0])
    next_q = mlp_forward(critic_target.net, torch.cat([batch.next_obs, next_actions], -1))[0]
    target = batch.rewards + config.gamma * (1.0 - batch.terminated) * next_q.squeeze(-1)

    q, saved = mlp_forward(critic.net, torch.cat([batch.obs, batch.actions], -1))
    q_err = q.squeeze(-1) - target
    q_loss = q_err.square().mean()
    mlp_backward(critic.net, saved, q_err.mul(2.0 / n).unsqueeze(-1))
    optimizers["critic"].step()

    pre_tanh, actor_saved = mlp_forward(actor.net, batch.obs)
    mu = torch.tanh(pre_tanh)
    q_pi, saved = mlp_forward(critic.net, torch.cat([batch.obs, mu], -1))
    pi_loss = -q_pi.mean()
    d_input = mlp_backward(
        critic.net, saved, torch.full_like(q_pi, -1.0 / n), param_grads=False, input_grad=True
    )
    assert d_input is not None
    d_pre_tanh = torch.ops.aten.tanh_backward(d_input[:, obs_dim:], mu)
    mlp_backward(actor.net, actor_saved, d_pre_tanh)
    optimizers["actor"].step()
    return q_loss, pi_loss


@dataclass
class _Schedule:
    """DDPG's loop counters between reports (saved with the training state)."""

    updates_due: int
    next_report: int

    def state_dict(self) -> dict[str, int]:
        return {"updates_due": self.updates_due, "next_report": self.next_report}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.updates_due, self.next_report = int(state["updates_due"]), int(state["next_report"])


def train(config: DDPGConfig, task: TrainingTask) -> TrainResult:
    """Train DDPG on the task's env until its budget is spent; its callback hears a report
    every ``config.report_every`` env steps, after which its checkpointing saves the resumable
    training state when due (``gppo.algorithms.training_state``)."""
    env, seed, budget, callback = task.env, task.seed, task.budget, task.callback
    device, checkpointing = torch.device(task.device), task.checkpointing
    torch.manual_seed(seed)
    envs = make_vector_env(env)
    n = envs.num_envs
    obs_dim, act_dim = space_dims(envs)
    modules = build_modules(config, obs_dim, act_dim)
    for module in modules.values():
        module.to(device)
    arithmetic = resolve_arithmetic(config.update_matmuls)
    actor, critic = modules["actor"], modules["critic"]
    optimizers: dict[str, torch.optim.Optimizer] = {
        "actor": torch.optim.Adam(
            [flatten_parameters(actor)], lr=config.policy_lr, fused=device.type in ("cpu", "cuda")
        ),
        "critic": torch.optim.Adam(
            [flatten_parameters(critic)], lr=config.q_lr, fused=device.type in ("cpu", "cuda")
        ),
    }
    pairs = [(modules["actor_target"], actor), (modules["critic_target"], critic)]
    target_params = [p for t, _ in pairs for p in t.parameters()]
    source_params = [p for _, s in pairs for p in s.parameters()]
    normalizer = ObservationNormalizer(obs_dim, enabled=config.normalize_obs)
    scaler = ActionScaler(envs.single_action_space.low, envs.single_action_space.high)  # type: ignore[attr-defined]
    agent = Agent(actor, normalizer, scaler, device)  # type: ignore[arg-type]  # nn.Module.eval
    # The buffer never needs to hold more than the run will collect.
    capacity = config.buffer_size
    left = budget.steps_left(0)
    if left is not None:
        capacity = max(1, min(capacity, left + n))
    buffer = ReplayBuffer(capacity, obs_dim, act_dim)
    rng = np.random.default_rng(seed)
    generator = torch.Generator(device).manual_seed(seed)
    run = EnvRun(envs, envs.reset(seed=seed)[0], 0, normalizer, EpisodeTracker(n))
    schedule = _Schedule(0, config.report_every)
    losses: list[tuple[Tensor, Tensor]] = []
    parts = RunParts(modules, optimizers, generator, rng, {"buffer": buffer, "schedule": schedule})
    with closing(envs):
        checkpointer = start_checkpointer(("ddpg", config, env, seed), parts, run, checkpointing)
        while not budget.done(run.env_steps, run.tracker.count):
            obs = run.obs
            normalizer.update(obs)
            if run.env_steps < config.start_steps:
                actions = rng.uniform(-1.0, 1.0, size=(n, act_dim)).astype(np.float32)
            else:
                with torch.no_grad():
                    mu = actor(torch.from_numpy(normalizer(obs)).to(device))
                    noise = torch.randn(mu.shape, generator=generator, device=device)
                    actions = (mu + config.exploration_noise * noise).clamp(-1.0, 1.0).cpu().numpy()
            next_obs, rewards, terminated, truncated, info = envs.step(scaler.to_env(actions))
            done = terminated | truncated
            # Store the true next state; only termination cuts the bootstrap (not truncation).
            buffer.add(obs, actions, rewards, final_observations(next_obs, done, info), terminated)
            run.obs = next_obs
            run.env_steps += n
            run.tracker.step(rewards, done, run.env_steps)
            if run.env_steps >= config.update_after:
                schedule.updates_due += n
            if schedule.updates_due >= config.update_every:
                with products_in(arithmetic):
                    for _ in range(schedule.updates_due):
                        indices = buffer.sample_indices(config.batch_size, rng)
                        batch = buffer.gather(indices, device)
                        batch = batch._replace(
                            obs=_norm(normalizer, batch.obs),
                            next_obs=_norm(normalizer, batch.next_obs),
                        )
                        losses.append(update_step(batch, modules, optimizers, config))
                        polyak_update(target_params, source_params, config.polyak)
                schedule.updates_due = 0
            finished = budget.done(run.env_steps, run.tracker.count)
            if run.env_steps >= schedule.next_report or finished:
                schedule.next_report = run.env_steps + config.report_every
                metrics = {"sps": run.sps, "buffer_size": float(len(buffer))}
                if losses:
                    metrics["loss/q"] = float(torch.stack([q for q, _ in losses]).mean())
                    metrics["loss/policy"] = float(torch.stack([p for _, p in losses]).mean())
                    losses.clear()
                report_and_checkpoint(run, metrics, callback, agent, checkpointer, finished)
    return TrainResult.of_run(
        run, agent, modules, optimizers, numerics={"update_matmuls": arithmetic}
    )


def _norm(normalizer: ObservationNormalizer, obs: Tensor) -> Tensor:
    """Normalise a sampled batch with the current statistics (identity when disabled)."""
    if not normalizer.enabled:
        return obs
    return torch.from_numpy(normalizer(obs.cpu().numpy())).to(obs.device)
