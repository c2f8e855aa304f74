"""The options that run GPPO and PPO the way the GPPO authors' code and Stable-Baselines3 do:
each one against a hand computation or the behaviour it names, and each default unchanged."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from gppo.agent import ActionScaler
from gppo.algorithms import Budget, get_algorithm, ppo, train
from gppo.algorithms.failing_stop import FailingRunStop
from gppo.algorithms.gppo import build_modules, gppo_loss, gppo_value_loss
from gppo.algorithms.gppo_config import GPPOConfig
from gppo.algorithms.training_state import STATE_FORMAT, check_resumable, header
from gppo.algorithms.value_scale import ValueScale
from gppo.choices import ActionMode
from gppo.envs import EnvSpec
from gppo.errors import UsageError
from gppo.evaluation import ACTION_MODES
from gppo.models.flat import flatten_parameters
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.gp_policy import GPPolicy
from gppo.models.mixture import AUTHORS_SAMPLING, Mixture, Sampling
from gppo.models.mlp import DeterministicActor, GaussianPolicy, ValueNet

F64 = torch.float64


def _model(config: GPPOConfig, obs_dim: int = 3, act_dim: int = 2) -> GPActorCritic:
    torch.manual_seed(0)
    model = build_modules(config, obs_dim, act_dim)["model"]
    assert isinstance(model, GPActorCritic)
    return model.to(F64)


def _batch(n: int = 6, obs_dim: int = 3, act_dim: int = 2) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {
        "obs": torch.randn(n, obs_dim, generator=g, dtype=F64),
        "actions": torch.randn(n, act_dim, generator=g, dtype=F64),
        "log_probs": -2.0 + 0.1 * torch.randn(n, generator=g, dtype=F64),
        "advantages": torch.randn(n, generator=g, dtype=F64),
        "targets": torch.randn(n, generator=g, dtype=F64),
    }


SMALL = {"num_inducing": 4, "num_sigma_points": 3, "target_kl": None}


def test_kl_weight_per_minibatch_counts_the_kl_in_both_objectives_over_the_nominal_size() -> None:
    """The authors': beta * KL / B in the policy's objective and vf_coef times it in the
    value's, B the nominal minibatch size (a smaller last minibatch still divides by it)."""
    ours = GPPOConfig(**SMALL, beta=0.5, vf_coef=0.7, minibatch_size=4)
    theirs = GPPOConfig(**SMALL, beta=0.5, vf_coef=0.7, minibatch_size=4, kl_weight="per_minibatch")
    model, batch = _model(ours), _batch(n=6)  # 6 rows: larger than the nominal 4
    out_ours, out_theirs = gppo_loss(ours, model, batch, 100), gppo_loss(theirs, model, batch, 100)
    assert out_ours is not None
    assert out_theirs is not None
    kl = out_ours[1]["kl"].item()
    assert kl > 0
    difference = out_theirs[0].item() - out_ours[0].item()
    assert difference == pytest.approx(kl * ((1 + 0.7) * 0.5 / 4 - 0.5 / 100), rel=1e-9)
    # A value-only step: vf_coef * beta * KL(value layers) / B.
    value_ours = gppo_value_loss(ours, model, batch, 100)[0].item()
    value_theirs = gppo_value_loss(theirs, model, batch, 100)[0].item()
    value_kl = model.value_kl_divergence().item()
    assert value_theirs - value_ours == pytest.approx(value_kl * (0.7 * 0.5 / 4 - 0.5 / 100))


def test_sampled_entropy_is_minus_the_mean_log_probability_of_the_rollout_actions() -> None:
    config = GPPOConfig(**SMALL, entropy="sampled")
    model, batch = _model(config), _batch()
    out = gppo_loss(config, model, batch, 10)
    assert out is not None
    with torch.no_grad():
        policy = model.policy(model.factorise(), batch["obs"])
    expected = -policy.log_prob(batch["actions"]).mean().item()
    assert out[1]["entropy"].item() == pytest.approx(expected, rel=1e-12)
    bound = gppo_loss(GPPOConfig(**SMALL), model, batch, 10)
    assert bound is not None
    assert bound[1]["entropy"].item() != pytest.approx(expected)


def test_multitask_likelihood_adds_a_global_noise_to_each_dimension() -> None:
    """GPyTorch's rank-0 MultitaskGaussianLikelihood: task noise + global noise, each
    1e-4 + softplus(raw), so 2 * (1e-4 + log 2) per dimension at init; the global noise is a
    parameter of the policy side."""
    model = _model(GPPOConfig(**SMALL, policy_likelihood="multitask"), act_dim=3)
    torch.testing.assert_close(
        model.policy_noise, torch.full((3,), 2 * (1e-4 + math.log(2.0)), dtype=F64)
    )
    with torch.no_grad():
        model.raw_policy_global_noise.fill_(1.0)
    expected = 1e-4 + math.log(2.0) + 1e-4 + math.log1p(math.e)
    torch.testing.assert_close(model.policy_noise, torch.full((3,), expected, dtype=F64))
    policy_side, _ = model.parameter_split()
    assert any(p is model.raw_policy_global_noise for p in policy_side)
    ours = _model(GPPOConfig(**SMALL), act_dim=3)
    assert not hasattr(ours, "raw_policy_global_noise")
    torch.testing.assert_close(ours.policy_noise, torch.full((3,), 1e-4 + math.log(2.0), dtype=F64))


def test_gpytorch_linear_mean_init_draws_weights_and_bias_from_a_standard_normal() -> None:
    hidden = (12,)
    theirs = _model(GPPOConfig(**SMALL, linear_mean_init="gpytorch", policy_hidden=hidden), 16)
    ours = _model(GPPOConfig(**SMALL, policy_hidden=hidden), 16)
    with torch.no_grad():
        first_theirs, first_ours = theirs.policy_net.layers[0], ours.policy_net.layers[0]
        # 12 x 16 weights: a standard normal's std is 1, ours 1/sqrt(16) = 0.25.
        assert 0.8 < float(first_theirs.mean_weight.std()) < 1.2
        assert 0.2 < float(first_ours.mean_weight.std()) < 0.3
        assert float(first_theirs.mean_bias.abs().max()) > 0.1
        assert float(first_ours.mean_bias.abs().max()) == 0.0


def _two_far_components(n: int, noise: float) -> Mixture:
    """Components at 0 and 100, latent variance 1e-6, likelihood noise ``noise``, equal weights."""
    mean = torch.tensor([0.0, 100.0], dtype=F64).view(2, 1, 1).expand(2, n, 1).clone()
    var = torch.full((2, n, 1), 1e-6 + noise, dtype=F64)
    return Mixture(torch.log(torch.tensor([0.5, 0.5], dtype=F64)), mean, var, torch.tensor([noise]))


def test_a_shared_component_is_one_draw_for_every_input_and_per_input_draws_differ() -> None:
    mixture = _two_far_components(64, 1e-6)
    for seed in range(5):
        shared = Sampling("shared").draw(mixture, torch.Generator().manual_seed(seed))
        near_100 = shared > 50
        assert bool(near_100.all()) or not bool(near_100.any())
    per_input = Sampling().draw(mixture, torch.Generator().manual_seed(0))
    assert 0 < int((per_input > 50).sum()) < 64  # all 64 alike: probability 2^-63


def test_latent_only_samples_leave_the_likelihood_noise_out() -> None:
    mixture = _two_far_components(2000, noise=4.0)
    latent = Sampling(latent_only=True).draw(mixture, torch.Generator().manual_seed(0))
    full = Sampling().draw(mixture, torch.Generator().manual_seed(0))
    near = lambda x: torch.minimum(x.abs(), (x - 100).abs())  # noqa: E731  # distance to a mean
    assert float(near(latent).max()) < 0.01  # latent std 1e-3
    assert 1.8 < float(near(full).square().mean().sqrt()) < 2.2  # noise std 2
    with pytest.raises(ValueError, match="likelihood noise"):
        Sampling(latent_only=True).draw(
            Mixture(mixture.log_weights, mixture.mean, mixture.var), torch.Generator()
        )


def test_the_model_samples_as_its_config_says_when_acting() -> None:
    config = GPPOConfig(**SMALL, component_draw="shared", sample_noise="latent")
    model = _model(config)
    assert model.sampling == Sampling("shared", latent_only=True)
    assert _model(GPPOConfig(**SMALL)).sampling == Sampling("per_input", latent_only=False)


def test_each_action_mode_acts_as_it_says_whatever_the_config_samples_with() -> None:
    """``mean`` is the mixture's mean, ``sampled`` the config's own sampler, ``authors`` the
    authors' (shared component, latent only) even for a GPPO trained with ours."""
    model = _model(GPPOConfig(**SMALL))  # ours: a component per input, likelihood noise in
    policy = GPPolicy(model)
    obs = _batch(16)["obs"]
    mixture = model.policy(policy.factors(), obs)

    def acted(mode: ActionMode) -> torch.Tensor:
        return policy.act(obs, mode, torch.Generator().manual_seed(3))

    def drawn(sampling: Sampling) -> torch.Tensor:
        return sampling.draw(mixture, torch.Generator().manual_seed(3))

    torch.testing.assert_close(acted("mean"), mixture.moments()[0], rtol=0, atol=0)
    torch.testing.assert_close(acted("sampled"), drawn(model.sampling), rtol=0, atol=0)
    torch.testing.assert_close(acted("authors"), drawn(AUTHORS_SAMPLING), rtol=0, atol=0)
    assert Sampling("shared", latent_only=True) == AUTHORS_SAMPLING
    assert not torch.equal(acted("authors"), acted("sampled"))


def test_a_gaussian_policy_samples_alike_in_both_sampled_modes_and_ddpg_in_every_mode() -> None:
    torch.manual_seed(0)
    gaussian = GaussianPolicy(3, 2, (8,), "tanh", 0.0)
    actor = DeterministicActor(3, 2, (8,), "tanh")
    obs = torch.randn(5, 3)
    draws = [gaussian.act(obs, m, torch.Generator().manual_seed(1)) for m in ("sampled", "authors")]
    torch.testing.assert_close(draws[0], draws[1], rtol=0, atol=0)
    assert not torch.equal(draws[0], gaussian.act(obs, "mean", None))
    acts = [actor.act(obs, m, torch.Generator().manual_seed(1)) for m in ACTION_MODES]
    for other in acts[1:]:
        torch.testing.assert_close(acts[0], other, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("handling", "expected"),
    [
        ("scaled", [-0.4, 0.4, 0.12, 0.4]),  # [-1, 1] mapped onto the box, then clipped
        ("clipped", [-0.4, 0.4, 0.3, 0.4]),  # the env's units, clipped
        ("raw", [-1.0, 1.0, 0.3, 2.5]),  # the env's units, as they are
    ],
)
def test_action_handling_on_a_box_other_than_minus_one_to_one(
    handling: Any, expected: list[float]
) -> None:
    scaler = ActionScaler(np.full(4, -0.4), np.full(4, 0.4), handling)
    actions = np.array([[-1.0, 1.0, 0.3, 2.5]], dtype=np.float32)
    np.testing.assert_allclose(scaler.to_env(actions)[0], expected, rtol=1e-6)


def test_ppo_standardises_advantages_per_minibatch_when_asked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """SB3's scope: every minibatch the policy sees has mean 0 and std 1; ours: the rollout."""
    seen: dict[str, list[torch.Tensor]] = {"rollout": [], "minibatch": []}
    real = ppo.policy_terms_and_grads

    def spy(policy: Any, mb: Any, *args: Any) -> Any:
        seen[scope].append(mb.advantages.clone())
        return real(policy, mb, *args)

    monkeypatch.setattr(ppo, "policy_terms_and_grads", spy)
    g = torch.Generator().manual_seed(0)
    n, obs_dim, act_dim = 40, 3, 2
    data = {
        "obs": torch.randn(n, obs_dim, generator=g),
        "actions": torch.randn(n, act_dim, generator=g),
        "log_probs": torch.randn(n, generator=g) - 2,
        # A trend, so that a minibatch's mean differs from the rollout's.
        "advantages": torch.linspace(-5, 15, n) + torch.randn(n, generator=g),
        "returns": torch.randn(n, generator=g),
    }
    for scope in ("rollout", "minibatch"):
        config = ppo.PPOConfig(
            minibatch_size=10, epochs=1, target_kl=None, advantage_scope=scope, hidden=(8,)
        )
        torch.manual_seed(0)
        modules = ppo.build_modules(config, obs_dim, act_dim)
        policy, value = modules["policy"], modules["value"]
        assert isinstance(policy, GaussianPolicy)
        assert isinstance(value, ValueNet)
        optimizers: dict[str, torch.optim.Optimizer] = {
            name: torch.optim.Adam([flatten_parameters(modules[name])], lr=1e-3)
            for name in ("policy", "value")
        }
        ppo.update(
            config, policy, value, optimizers, data, ValueScale(True), np.random.default_rng(0)
        )
    rollout_wide = (data["advantages"] - data["advantages"].mean()) / data["advantages"].std()
    assert len(seen["minibatch"]) == 4
    for adv in seen["minibatch"]:
        assert abs(float(adv.mean())) < 1e-5
        assert float(adv.std()) == pytest.approx(1.0, rel=1e-5)
    got = torch.cat(seen["rollout"])
    torch.testing.assert_close(got.sort().values, rollout_wide.sort().values, rtol=0, atol=1e-5)
    assert max(abs(float(a.mean())) for a in seen["rollout"]) > 0.3


def test_the_failing_run_stop_checks_at_each_new_multiple_once_the_window_is_full() -> None:
    rule = FailingRunStop(every=4, window=3, below=50.0)
    low = [10.0] * 9
    assert not rule.stops(low[:3], 0)  # no multiple of 4 reached yet
    assert rule.stops(low[:4], 3)  # episode 4: mean 10 < 50
    assert not rule.stops(low[:7], 4)  # 7 // 4 == 4 // 4: no new multiple
    assert rule.stops(low[:9], 7)  # 8 crossed inside the update, checked after it
    assert not FailingRunStop(every=2, window=3, below=50.0).stops(low[:2], 0)  # window short
    assert not rule.stops([10.0, 10.0, 60.0, 80.0], 0)  # mean of the last 3 is 50: not below
    with pytest.raises(ValueError, match="must be positive"):
        FailingRunStop(every=0, window=3, below=0.0)


def test_a_failing_run_ends_at_the_check_and_a_learning_one_trains_its_budget() -> None:
    """Pendulum-v1 returns are about -1200: below 50 at the first check (4 episodes, after the
    second update of 2 envs x 200 steps); with a threshold below them the whole budget runs."""
    env = EnvSpec("Pendulum-v1", num_envs=2)
    base = {"rollout_steps": 200, "epochs": 1, "hidden": [8], "stop_failing_every": 4}
    base |= {"stop_failing_window": 3}
    _, stopped = train("ppo", env, 0, Budget(4000), base | {"stop_failing_below": 50.0})
    assert (stopped.episodes, stopped.env_steps) == (4, 800)
    _, full = train("ppo", env, 0, Budget(1600), base | {"stop_failing_below": -1e9})
    assert (full.episodes, full.env_steps) == (8, 1600)
    with pytest.raises(UsageError, match="stop_failing_every must be positive"):
        get_algorithm("gppo").make_config({"stop_failing_every": 0})


def test_a_training_state_saved_before_the_options_existed_resumes_under_their_defaults() -> None:
    """A state written before a field was added lacks it; it computed as the field's
    ADDED_LATER value, so it resumes at that value and is refused at another."""
    config = GPPOConfig()
    env = EnvSpec("Walker2d-v5")
    state = header("gppo", config, env, 0, 100) | {"format": STATE_FORMAT}
    for key in GPPOConfig.ADDED_LATER:
        del state["config"][key]
    check_resumable(state, "gppo", config, env, 0)
    with pytest.raises(UsageError, match="kl_weight differ"):
        check_resumable(state, "gppo", GPPOConfig(kl_weight="per_minibatch"), env, 0)
