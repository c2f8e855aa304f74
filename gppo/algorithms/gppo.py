"""GPPO: PPO whose actor and critic are Deep Sigma-Point Processes (arXiv 2511.18214).

The objective is the paper's ``L_GPPO``, written here as a loss to minimise::

    loss = -E_t[min(r_t A_t, clip(r_t, 1-eps, 1+eps) A_t)]
           + c1 * E_t[-log p_dspp(V_target_t | s_t)]      # the value mixture's NLL
           - c2 * E_t[H[pi(.|s_t)]]                       # entropy (a lower bound, see Mixture)
           + beta * sum_layers KL(q(U) || p(U)) / N        # each layer's KL once

``E_t`` averages over a minibatch, so the KL enters *per datum*: divided by the number of
transitions ``N`` in the rollout, as GPyTorch's DeepPredictiveLogLikelihood divides it by
``num_data``. The value NLL is a proper scoring rule on the predictive mixture (not an MSE).

Rollouts act with the mixture policy (a component per env and per step, likelihood noise
included) from cached factorisations, and GAE uses one Thompson-style sample of the value
mixture per state (or its mean, by option). Defaults are the authors' Walker2d settings, except
the architecture (the paper's two separate DSPPs by default; the authors' shared trunk by
option), the value-target normalisation without which the GP critic lags far behind the returns
(its output scale starts at 1), and KL early stopping by the same rule as our PPO's (Spinning
Up's: once the policy's KL over the whole rollout is above the limit, only the value side
trains), so that a study compares like with like.
"""

from __future__ import annotations

import logging
import time
from contextlib import closing

import numpy as np
import torch
from torch import Tensor, nn

from gppo.agent import Agent
from gppo.algorithms.buffers import Rollout, flatten_rollout
from gppo.algorithms.early_stopping import KLStop, MinibatchStep, approx_kl, kl_stopped_epochs
from gppo.algorithms.failing_stop import failing_stop
from gppo.algorithms.gppo_config import GPPOConfig
from gppo.algorithms.losses import clipped_surrogate, normalise_advantages
from gppo.algorithms.reporting import report_update
from gppo.algorithms.result import TrainResult
from gppo.algorithms.rollout import EnvLoop
from gppo.algorithms.task import TrainingTask
from gppo.algorithms.training_state import RunParts, start_checkpointer
from gppo.algorithms.value_scale import ValueScale
from gppo.errors import NumericalError
from gppo.models.flat import flatten_tensors
from gppo.models.gp_actor_critic import Factors, GPActorCritic
from gppo.models.gp_policy import GPPolicy
from gppo.models.matmul_precision import resolve as resolve_gradient_products
from gppo.models.mixture import Mixture, Sampling

log = logging.getLogger(__name__)


def sampling_of(config: GPPOConfig) -> Sampling:
    """How ``config``'s GPPO samples its mixtures when acting."""
    return Sampling(
        "shared" if config.component_draw == "shared" else "per_input",
        config.sample_noise == "latent",
    )


def kl_term(config: GPPOConfig, kl: Tensor, num_data: int, value_only: bool = False) -> Tensor:
    """The KL's part of the loss (``config.kl_weight``): ``beta * kl / num_data`` once, or the
    authors' ``beta * kl / minibatch_size`` in the policy's objective and ``vf_coef`` times
    it in the value's (only the latter for a ``value_only`` step)."""
    if config.kl_weight == "per_transition":
        return config.beta * kl / num_data
    weight = config.vf_coef if value_only else 1.0 + config.vf_coef
    return weight * config.beta * kl / config.minibatch_size


def build_modules(config: GPPOConfig, obs_dim: int, act_dim: int) -> dict[str, nn.Module]:
    """The GP actor-critic (call after seeding torch: initialisation is random)."""
    model = GPActorCritic(
        obs_dim,
        act_dim,
        config.architecture,
        config.policy_hidden if config.policy_hidden is not None else (act_dim,),
        config.value_hidden if config.value_hidden is not None else (act_dim,),
        config.num_inducing,
        config.num_sigma_points,
        config.covariance,
        config.jitter,
        config.linear_mean_init,
        config.policy_likelihood,
        sampling_of(config),
    )
    model.set_gradient_products(resolve_gradient_products(config.gradient_products))
    return {"model": model}


def make_policy(modules: dict[str, nn.Module]) -> GPPolicy:
    model = modules["model"]
    assert isinstance(model, GPActorCritic)
    return GPPolicy(model)


def gppo_loss(
    config: GPPOConfig,
    model: GPActorCritic,
    batch: dict[str, Tensor],
    num_data: int,
    kl_limit: float | None = None,
) -> tuple[Tensor, dict[str, Tensor]] | None:
    """The minibatch loss (module docstring) and its terms; ``None`` when ``kl_limit`` is given
    and the minibatch's approximate KL exceeds it (SB3's early stopping).

    ``batch`` holds ``obs (B, obs_dim)``, ``actions (B, A)``, ``log_probs (B,)``,
    ``advantages (B,)`` and ``targets (B,)`` (normalised value targets).
    """
    factors = model.factorise()
    policy, value = model.both(factors, batch["obs"])
    log_probs = policy.log_prob(batch["actions"])
    surrogate = clipped_surrogate(
        log_probs, batch["log_probs"], batch["advantages"], config.clip_eps
    )
    if kl_limit is not None and surrogate.approx_kl.item() > kl_limit:
        return None
    value_nll = -value.log_prob(batch["targets"].unsqueeze(-1)).mean()
    if config.entropy == "sampled":
        entropy = -log_probs.mean()
    else:
        entropy = policy.entropy_lower_bound().mean()
    kl = model.kl_divergence()
    loss = (
        surrogate.loss
        + config.vf_coef * value_nll
        - config.ent_coef * entropy
        + kl_term(config, kl, num_data)
    )
    terms = {
        "loss/policy": surrogate.loss,
        "loss/value_nll": value_nll,
        "entropy": entropy,
        "kl": kl,
        "approx_kl": surrogate.approx_kl,
        "clip_fraction": surrogate.clip_fraction,
    }
    return loss, terms


def gppo_value_loss(
    config: GPPOConfig, model: GPActorCritic, batch: dict[str, Tensor], num_data: int
) -> tuple[Tensor, dict[str, Tensor]]:
    """The value side's part of the loss, for steps after the policy has stopped:
    ``c1 * E[-log p_dspp(V_target | s)] + beta * KL(value-only layers) / N``.

    ``batch`` needs ``obs (B, obs_dim)`` and ``targets (B,)``.
    """
    value = model.value(model.factorise(policy=False), batch["obs"])
    value_nll = -value.log_prob(batch["targets"].unsqueeze(-1)).mean()
    loss = config.vf_coef * value_nll + kl_term(
        config, model.value_kl_divergence(), num_data, value_only=True
    )
    return loss, {"loss/value_nll": value_nll}


@torch.no_grad()
def rollout_approx_kl(model: GPActorCritic, data: dict[str, Tensor]) -> float:
    """The approximate KL between the rollout's policy and the current one over the whole
    rollout: ``data`` holds ``obs (N, obs_dim)``, ``actions (N, A)``, ``log_probs (N,)``."""
    factors = model.factorise(value=False)
    log_probs = [
        model.policy(factors, data["obs"][start : start + 1024]).log_prob(
            data["actions"][start : start + 1024]
        )
        for start in range(0, data["obs"].shape[0], 1024)  # bounded memory on long rollouts
    ]
    return float(approx_kl(torch.cat(log_probs), data["log_probs"]))


@torch.no_grad()
def uncertainty_metrics(
    model: GPActorCritic, factors: Factors, obs: Tensor, targets: Tensor, value_std: float
) -> dict[str, float]:
    """What GPPO's uncertainty looks like on a rollout, before the update that uses it.

    Args:
        obs: ``(N, obs_dim)`` the rollout's normalised observations.
        targets: ``(N,)`` their normalised value targets.
        value_std: the value-target scale, to report the value std in return units.

    Returns:
        ``uncertainty/policy_std`` (mean predictive std of the action mixture),
        ``uncertainty/value_std`` (of the value mixture, return units) and
        ``calibration/value_50`` / ``calibration/value_90``: the fraction of value targets
        inside the central 50% / 90% predictive intervals (well calibrated: 0.5 / 0.9).
    """
    out: dict[str, list[Tensor]] = {"p": [], "v": [], "c": []}
    for start in range(0, obs.shape[0], 1024):  # bounded memory on long rollouts
        sl = slice(start, start + 1024)
        policy, value = model.both(factors, obs[sl])
        out["p"].append(policy.moments()[1].sqrt().mean(-1))
        out["v"].append(value.moments()[1].sqrt().squeeze(-1))
        out["c"].append(value.cdf(targets[sl]))
    cdf = torch.cat(out["c"])
    return {
        "uncertainty/policy_std": float(torch.cat(out["p"]).mean()),
        "uncertainty/value_std": float(torch.cat(out["v"]).mean()) * value_std,
        "calibration/value_50": float(((cdf >= 0.25) & (cdf <= 0.75)).float().mean()),
        "calibration/value_90": float(((cdf >= 0.05) & (cdf <= 0.95)).float().mean()),
    }


def check_finite(model: nn.Module) -> None:
    """Raise :class:`NumericalError` naming the first parameter that holds a NaN or inf."""
    for name, param in model.named_parameters():
        if not bool(torch.isfinite(param).all()):
            raise NumericalError(f"parameter {name} is not finite")


def update(
    config: GPPOConfig,
    model: GPActorCritic,
    optimizers: dict[str, torch.optim.Optimizer],
    data: dict[str, Tensor],
    rng: np.random.Generator,
    env_steps: int,
) -> dict[str, float]:
    """Minibatch epochs of the GPPO loss with KL early stopping (``config.kl_stop``).

    ``optimizers`` holds ``policy`` (every parameter the policy depends on) and ``value`` (the
    value-only ones), each over one flat parameter, so the value side can step alone. Raises
    :class:`NumericalError` on a NaN loss or parameter.
    """
    n = len(data["targets"])

    def grads(step: MinibatchStep) -> dict[str, Tensor] | None:
        batch = {
            k: data[k][step.indices]
            for k in ("obs", "actions", "log_probs", "advantages", "targets")
        }
        if step.policy_active:
            out = gppo_loss(config, model, batch, n, step.kl_limit)
            if out is None:
                return None
        else:
            out = gppo_value_loss(config, model, batch, n)
        loss, terms = out
        if not torch.isfinite(loss):
            raise NumericalError(
                f"GPPO loss is {loss.item()} at env step {env_steps} (epoch {step.epoch}, "
                f"minibatch {step.number}); terms: "
                + ", ".join(f"{k}={v.item():.4g}" for k, v in terms.items())
            )
        for optimizer in optimizers.values():  # in place: the grads are views (flat.py)
            optimizer.zero_grad(set_to_none=False)
        loss.backward()  # type: ignore[no-untyped-call]  # torch stubs
        return terms

    def check(stepped: list[Tensor]) -> None:
        if not all(bool(torch.isfinite(p).all()) for p in stepped):
            check_finite(model)  # names the parameter

    return kl_stopped_epochs(
        KLStop(config.kl_stop, config.target_kl),
        config.epochs,
        n,
        config.minibatch_size,
        rng,
        grads,
        optimizers,
        config.max_grad_norm,
        lambda: rollout_approx_kl(model, data),
        check,
    )


def train(config: GPPOConfig, task: TrainingTask) -> TrainResult:
    """Train GPPO on the task's env until its budget is spent; its callback hears each update.

    Each update: the layers factorised once, a rollout of ``config.rollout_steps`` per env that
    acts with the mixture policy from those factors, GAE over it (:func:`flatten_rollout`), the
    rollout's uncertainty and calibration (:func:`uncertainty_metrics`), then :func:`update`'s
    KL-stopped epochs. ``checkpointing`` saves the resumable training state on its schedule
    and/or resumes from one (``gppo.algorithms.training_state``).
    """
    env, seed, budget, callback = task.env, task.seed, task.budget, task.callback
    device, checkpointing = torch.device(task.device), task.checkpointing
    torch.manual_seed(seed)
    loop = EnvLoop.open(env, seed, config.normalize_obs, device, config.action_handling)
    modules = build_modules(config, loop.obs_dim, loop.act_dim)
    model = modules["model"]
    assert isinstance(model, GPActorCritic)
    model.to(device)
    # Two flat parameters (gppo.models.flat): what the policy depends on, and the value-only
    # rest, each with its own Adam so that the value side can step alone (KL early stopping).
    optimizers: dict[str, torch.optim.Optimizer] = {
        name: torch.optim.Adam(
            [flatten_tensors(params)],
            lr=config.lr,
            eps=config.adam_eps,
            fused=device.type in ("cpu", "cuda"),
        )
        for name, params in zip(("policy", "value"), model.parameter_split(), strict=True)
    }
    value_scale = ValueScale(config.normalize_values)
    generator = torch.Generator(device).manual_seed(seed)
    rng = np.random.default_rng(seed)
    rollout = Rollout(config.rollout_steps, loop.num_envs, loop.obs_dim, loop.act_dim)
    acting = make_policy(modules)  # the agent's policy, whose own cache serves evaluations
    sampling = sampling_of(config)

    def value_of(mixture: Mixture) -> Tensor:
        if config.value_estimate == "sample":
            v = sampling.draw(mixture, generator)
        else:
            v = mixture.moments()[0]
        return value_scale.to_returns(v.squeeze(-1))

    # A rollout acts with the factorisations made before it (``factors``, below).
    def value_fn(obs: Tensor) -> Tensor:
        return value_of(model.value(factors, obs))

    def policy_step(obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        policy, value = model.both(factors, obs)
        actions = sampling.draw(policy, generator)
        return actions, policy.log_prob(actions), value_of(value)

    agent = Agent(acting, loop.normalizer, loop.scaler, device)
    parts = RunParts(modules, optimizers, generator, rng, {"value_scale": value_scale})
    with closing(loop.envs):
        checkpointer = start_checkpointer(("gppo", config, env, seed), parts, loop, checkpointing)
        acting.invalidate()  # parameters may have been restored
        failing = failing_stop(
            config.stop_failing_every, config.stop_failing_window, config.stop_failing_below
        )
        while not budget.done(loop.env_steps, loop.tracker.count):
            steps = loop.rollout_length(budget, config.rollout_steps)
            t0 = time.perf_counter()
            try:
                check_finite(model)
                with torch.no_grad():
                    factors = model.factorise()
                loop.collect(rollout, steps, policy_step, value_fn, config.truncation)
                if not np.isfinite(rollout.actions[:steps]).all():
                    raise NumericalError(
                        f"GPPO produced non-finite actions before env step {loop.env_steps}"
                    )
                t1 = time.perf_counter()
                data = flatten_rollout(rollout, steps, config.gamma, config.gae_lambda, device)
                # Calibration first, in the units the rollout's (pre-update) critic predicted in.
                metrics = uncertainty_metrics(
                    model,
                    factors,
                    data["obs"],
                    value_scale.to_normalised(data["returns"]),
                    value_scale.std,
                )
                value_scale.update(data["returns"].cpu().numpy())
                data["targets"] = value_scale.to_normalised(data["returns"])
                if config.normalize_advantages:
                    data["advantages"] = normalise_advantages(data["advantages"])
                metrics |= update(config, model, optimizers, data, rng, loop.env_steps)
            except NumericalError as err:
                raise NumericalError(f"GPPO diverged at env step {loop.env_steps}: {err}") from err
            acting.invalidate()  # the agent handed to callbacks must act with the new parameters
            if report_update(loop, budget, metrics, t0, t1, callback, agent, checkpointer, failing):
                break
    extra_state = {"value_scale": value_scale.stats.state_dict()}
    numerics: dict[str, str] = {"gradient_products": model.gradient_products}
    return TrainResult.of_run(loop, agent, modules, optimizers, extra_state, numerics)
