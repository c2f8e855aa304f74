"""``preset: authors`` against GPPO assembled from GPyTorch's public API the way the GPPO authors'
code assembles it (``gppo.models.reference.AuthorsReference``): one shared-trunk DSPP, a rank-0
``MultitaskGaussianLikelihood`` with its global noise, ``DeepPredictiveLogLikelihood`` with
``num_data`` the minibatch size for the clipped surrogate and for the value, each with the whole
model's KL, a sampled entropy, and the sampler that draws one component for every env from the
latent variance only.

On the same parameters and minibatch (float64): the loss, the policy's log-probabilities, the
value NLL, the KL and every gradient agree to tight tolerance, and so do samples drawn from the
same random stream. Each mutation towards our own default (the KL scale, the KL in one objective
only, a component per env, samples with the likelihood noise, a per-dimension likelihood) is
shown to break the agreement, so the check can tell.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch import Tensor

from gppo.algorithms import gppo as gppo_algorithm
from gppo.algorithms.gppo import build_modules, gppo_loss
from gppo.algorithms.gppo_config import GPPOConfig
from gppo.algorithms.presets import preset_overrides
from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.reference import AuthorsReference, authors_sample

F64 = torch.float64
OBS, ACT, M, Q = 5, 3, 12, 4
MINIBATCH, ROWS, ROLLOUT = 16, 12, 200  # a last minibatch: fewer rows than the nominal size


def _config(**changes: Any) -> GPPOConfig:
    preset = preset_overrides("authors", "gppo", "Walker2d-v5")
    return GPPOConfig(
        **(
            preset
            | {"num_inducing": M, "num_sigma_points": Q, "minibatch_size": MINIBATCH}
            | {"ent_coef": 0.05, "target_kl": None}  # an entropy weight that shows in the sums
            | changes
        )
    )


def _model(config: GPPOConfig) -> GPActorCritic:
    torch.manual_seed(2)
    model = build_modules(config, OBS, ACT)["model"]
    assert isinstance(model, GPActorCritic)
    model = model.to(F64)
    with torch.no_grad():  # away from the initial values, so that every term matters
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
        for net in (model.trunk, model.policy_head, model.value_head):
            net.layer(0).inducing_points.normal_(0.0, 1.0)
    return model


def _batch() -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(5)
    return {
        "obs": torch.randn(ROWS, OBS, generator=g, dtype=F64),
        "actions": torch.randn(ROWS, ACT, generator=g, dtype=F64),
        "log_probs": -4.0 + 0.3 * torch.randn(ROWS, generator=g, dtype=F64),
        "advantages": torch.randn(ROWS, generator=g, dtype=F64),
        "targets": 3.0 * torch.randn(ROWS, generator=g, dtype=F64),  # raw returns' scale
    }


def _close(a: Tensor, b: Tensor) -> bool:
    return bool(torch.allclose(a, b, rtol=1e-9, atol=1e-11))


def _gradient_pairs(model: GPActorCritic, ref: AuthorsReference) -> dict[str, tuple[Tensor, Any]]:
    pairs: dict[str, tuple[Tensor, Any]] = {}
    for part in ("trunk", "policy_head", "value_head"):
        ours_layer = getattr(model, part).layer(0)
        for name, ref_param in getattr(ref, part).parameter_pairs().items():
            pairs[f"{part}.{name}"] = (getattr(ours_layer, name), ref_param)
    pairs["quadrature weights"] = (model.raw_weights, ref.raw_quad_weights)
    pairs["policy task noise"] = (model.raw_policy_noise, ref.policy_likelihood.raw_task_noises)
    if hasattr(model, "raw_policy_global_noise"):
        pairs["policy global noise"] = (
            model.raw_policy_global_noise,
            ref.policy_likelihood.raw_noise,
        )
    pairs["value noise"] = (model.raw_value_noise, ref.value_likelihood.noise_covar.raw_noise)
    return pairs


def _disagreements(config: GPPOConfig) -> list[str]:
    """What differs between our GPPO under ``config`` and the authors' GPyTorch assembly built
    from the same parameters, on one minibatch: empty when they agree."""
    model, batch = _model(config), _batch()
    ref = AuthorsReference(model)
    ref.train()
    out = gppo_loss(config, model, batch, num_data=ROLLOUT)
    assert out is not None
    loss, terms = out
    loss.backward()  # type: ignore[no-untyped-call]  # torch stubs
    theirs = ref.objective(
        batch, MINIBATCH, config.beta, config.clip_eps, config.vf_coef, config.ent_coef
    )
    theirs["loss"].backward()
    with torch.no_grad():
        ours_log_probs = model.policy(model.factorise(), batch["obs"]).log_prob(batch["actions"])
    wrong = [
        name
        for name, ours, ref_value in (
            ("loss", loss, theirs["loss"]),
            ("policy log-probs", ours_log_probs, theirs["log_probs"]),
            ("value NLL", terms["loss/value_nll"], theirs["value_nll"]),
            ("KL", terms["kl"], theirs["kl"]),
        )
        if not _close(ours.detach(), ref_value.detach())
    ]
    for name, (ours_param, ref_param) in _gradient_pairs(model, ref).items():
        assert ours_param.grad is not None, name
        if not _close(ours_param.grad, ref_param.grad.reshape(ours_param.shape)):
            wrong.append(f"gradient of {name}")
    # Samples: the actions a rollout takes and the values GAE uses, from one random stream.
    with torch.no_grad():
        policy, value = model.both(model.factorise(), batch["obs"])
        ref_policy, ref_value = ref(batch["obs"])
        for name, ours_mix, ref_dist in (
            ("action samples", policy, ref_policy),
            ("value samples", value, ref_value),
        ):
            ours_draw = model.sampling.draw(ours_mix, torch.Generator().manual_seed(7))
            ref_draw = authors_sample(ref_dist, ref.quad_weights, torch.Generator().manual_seed(7))
            if not _close(ours_draw, ref_draw):
                wrong.append(name)
    return wrong


def test_the_authors_preset_equals_their_gpytorch_assembly() -> None:
    assert _disagreements(_config()) == []


KLTerm = Callable[..., Tensor]


def _kl_per_transition_in_both(config: GPPOConfig, kl: Tensor, n: int, value_only: bool = False):  # type: ignore[no-untyped-def]
    return (config.vf_coef if value_only else 1 + config.vf_coef) * config.beta * kl / n


def _kl_in_the_policy_objective_only(
    config: GPPOConfig, kl: Tensor, n: int, value_only: bool = False
):  # type: ignore[no-untyped-def]
    return config.beta * kl / config.minibatch_size


def _kl_over_the_rows_of_a_short_last_minibatch(
    config: GPPOConfig, kl: Tensor, n: int, value_only: bool = False
):  # type: ignore[no-untyped-def]
    return (1 + config.vf_coef) * config.beta * kl / ROWS


@pytest.mark.parametrize(
    ("kl_term", "changes", "expected"),
    [
        pytest.param(_kl_per_transition_in_both, {}, "loss", id="kl-scale-per-transition"),
        pytest.param(_kl_in_the_policy_objective_only, {}, "loss", id="kl-in-one-objective"),
        pytest.param(_kl_over_the_rows_of_a_short_last_minibatch, {}, "loss",
                     id="kl-over-actual-rows"),
        pytest.param(None, {"kl_weight": "per_transition"}, "loss", id="our-kl-weight"),
        pytest.param(None, {"component_draw": "per_env"}, "action samples",
                     id="component-per-env"),
        pytest.param(None, {"sample_noise": "likelihood"}, "action samples",
                     id="samples-with-noise"),
        pytest.param(None, {"policy_likelihood": "per_dimension"}, "policy log-probs",
                     id="per-dimension-likelihood"),
        pytest.param(None, {"entropy": "bound"}, "loss", id="entropy-bound"),
    ],
)  # fmt: skip
def test_each_mutation_towards_ours_is_detected(
    monkeypatch: pytest.MonkeyPatch, kl_term: KLTerm | None, changes: dict[str, Any], expected: str
) -> None:
    if kl_term is not None:
        monkeypatch.setattr(gppo_algorithm, "kl_term", kl_term)
    wrong = _disagreements(_config(**changes))
    assert expected in wrong, wrong
