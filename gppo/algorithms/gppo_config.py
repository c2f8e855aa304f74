"""GPPO's hyperparameters (:class:`GPPOConfig`), importable without torch: a study file's
checks build it (``gppo.algorithms.catalogue``); ``gppo.algorithms.gppo`` trains with it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from gppo.algorithms import config_checks as checks
from gppo.choices import (
    ActionHandling,
    Architecture,
    CovarianceKind,
    KLStopRule,
    LinearMeanInit,
    MatmulArithmetic,
    PolicyLikelihood,
    Truncation,
)


@dataclass(frozen=True)
class GPPOConfig:
    """GPPO's hyperparameters; every field can be overridden by name."""

    rollout_steps: int = 286
    epochs: int = 9
    minibatch_size: int = 512
    gamma: float = 0.999
    gae_lambda: float = 0.9
    clip_eps: float = 0.156
    target_kl: float | None = 0.01
    """KL early stopping: the policy stops once the approximate KL exceeds 1.5x this (see
    ``kl_stop``); ``None`` disables early stopping."""
    kl_stop: KLStopRule = "rollout"
    """How ``target_kl`` is applied, as PPO's ``kl_stop``: ``"rollout"`` (default) measures the
    KL over the whole rollout after each epoch and then trains only the value side (its own
    layers, mixture weights and noise; a shared trunk is left alone, since the policy reads it);
    ``"minibatch"`` (SB3's rule) ends the whole update at the first minibatch above the limit."""
    lr: float = 2.54e-3
    vf_coef: float = 0.574
    """c1: weight of the value mixture's negative log-likelihood."""
    ent_coef: float = 2e-6
    """c2: weight of the entropy bonus."""
    beta: float = 0.5
    """Weight of the summed layer KLs (per datum, see the module docstring)."""
    max_grad_norm: float | None = 0.667
    architecture: Architecture = "separate"
    policy_hidden: tuple[int, ...] | None = None
    """Hidden widths of the policy DSPP (the trunk for ``shared_trunk``); default: (act_dim,)."""
    value_hidden: tuple[int, ...] | None = None
    """Hidden widths of the value DSPP (``separate`` only); default: (act_dim,)."""
    num_inducing: int = 128
    num_sigma_points: int = 8
    covariance: CovarianceKind = "mean_field"
    jitter: float = 1e-4
    """Added to the diagonals of ``K_zz`` and ``k(x, x)`` of every GP, as GPyTorch's
    ``VariationalStrategy`` adds its ``jitter_val`` (1e-4 for float32 parameters): the variance
    a GP keeps where it is most certain is about twice this. The authors' code also sets
    ``cholesky_jitter(1e-2)``, but that is only GPyTorch's fallback after a failed float32
    factorisation, and GPyTorch factorises ``K_zz`` in float64, so 1e-2 never applies; a 1e-2
    here floors every GP's variance at ~0.02 (``tests/engine/test_gppo_model.py``)."""
    #: Fields added after runs had been recorded, each with the value that computes as those
    #: runs did: a run's content hash leaves a field out at that value (``hashed_config``), so
    #: the runs made before it existed are still found as finished.
    ADDED_LATER: ClassVar[Mapping[str, Any]] = {
        "truncation": "bootstrap",
        "kl_weight": "per_transition",
        "entropy": "bound",
        "component_draw": "per_env",
        "sample_noise": "likelihood",
        "policy_likelihood": "per_dimension",
        "linear_mean_init": "scaled",
        "action_handling": "scaled",
        "stop_failing_every": None,
        "stop_failing_window": 50,
        "stop_failing_below": 50.0,
    }

    truncation: Truncation = "bootstrap"
    """A time-limit truncation in GAE: bootstrapped from the value of the episode's last state
    (``bootstrap``, ours: the episode was cut, not ended) or treated as a termination
    (``terminate``, the authors' code, which with gamma 0.999 values a fall and a time-out
    alike)."""
    value_estimate: Literal["sample", "mean"] = "sample"
    """Values for GAE: one sample of the predictive mixture per state (the paper) or its mean."""
    kl_weight: Literal["per_transition", "per_minibatch"] = "per_transition"
    """How the layers' KL enters the loss. ``per_transition`` (ours): ``beta * KL / N`` once, N
    the rollout's transitions, so that an epoch's minibatches add up to one ELBO over the
    rollout. ``per_minibatch`` (the authors' code: GPyTorch's ``DeepPredictiveLogLikelihood``
    with ``num_data`` the minibatch size, in the policy's and in the value's objective):
    ``(1 + vf_coef) * beta * KL / minibatch_size``, the nominal size also for a smaller last
    minibatch."""
    entropy: Literal["bound", "sampled"] = "bound"
    """The entropy bonus: a deterministic lower bound on the mixture's entropy (ours,
    ``Mixture.entropy_lower_bound``), or the authors' sampled estimate, minus the mean
    log-probability of the minibatch's rollout actions under the current policy."""
    component_draw: Literal["per_env", "shared"] = "per_env"
    """Acting (rollouts, stochastic evaluation, GAE's value samples): a mixture component drawn
    per env and step (ours), or one per step shared by all envs (the authors' code)."""
    sample_noise: Literal["likelihood", "latent"] = "likelihood"
    """Whether acting's samples include the likelihood noise (ours: a sample of the mixture
    whose log-probability is scored) or only the latent GP variance (the authors' code; the
    log-probability still includes the noise)."""
    policy_likelihood: PolicyLikelihood = "per_dimension"
    """The policy's noise: one per action dimension (ours) or GPyTorch's rank-0
    ``MultitaskGaussianLikelihood``, a global noise plus one per dimension (the authors')."""
    linear_mean_init: LinearMeanInit = "scaled"
    """Hidden layers' linear mean at init: ``randn / sqrt(d)`` and bias 0 (ours), or
    ``gpytorch.means.LinearMean``'s ``randn`` weights and bias (the authors')."""
    action_handling: ActionHandling = "scaled"
    """How actions reach the env (``gppo.agent.ActionHandling``): ``scaled`` (ours: the mixture
    acts in ``[-1, 1]``, mapped onto the env's box and clipped), ``clipped`` or ``raw`` (the
    authors': the sample goes to MuJoCo as it is)."""
    stop_failing_every: int | None = None
    """The GPPO authors' early stop (``gppo.algorithms.failing_stop``): at every this-many-th
    training episode, end the run if the mean return of the last ``stop_failing_window`` is
    below ``stop_failing_below``; ``None`` (default) never ends a run early."""
    stop_failing_window: int = 50
    stop_failing_below: float = 50.0
    normalize_advantages: bool = True
    normalize_obs: bool = True
    normalize_values: bool = True
    adam_eps: float = 1e-5
    gradient_products: MatmulArithmetic = "float32"
    """Arithmetic of the DSPP backward's two large products (``gppo.models.matmul_precision``):
    ``"bfloat16"`` uses the CPU's bfloat16 matrix units (inputs rounded, float32 accumulation;
    forwards stay float32), ``"float32"`` never does, ``"auto"`` takes bfloat16 where the CPU
    has those units. The default is float32: bfloat16 saved 0-15% of a Walker2d-v5 minibatch
    here and its effect on learning is not settled (benchmarks/gppo_numerics.py). The resolved
    choice is recorded with the run (``TrainResult.numerics``)."""

    def __post_init__(self) -> None:
        positive = (
            "rollout_steps",
            "epochs",
            "minibatch_size",
            "lr",
            "num_inducing",
            "num_sigma_points",
            "jitter",
        )
        checks.required_positive("gppo", self, positive)
        checks.discounts("gppo", self)
        checks.non_negative("gppo", self, ("beta", "vf_coef", "ent_coef"))
        checks.positive("gppo", self, ("clip_eps", "max_grad_norm", "adam_eps"))
        checks.target_kl("gppo", self)
        checks.positive("gppo", self, ("stop_failing_every", "stop_failing_window"))
        for name in ("policy_hidden", "value_hidden"):
            widths = getattr(self, name)
            if widths is not None and any(w <= 0 for w in widths):
                raise ValueError(f"gppo: {name} widths must be positive, got {widths}")
            # A DSPP's sigma points are quadrature over a hidden layer's output: with none, the
            # model has no mixture to sample from (and is a plain sparse GP, not a DSPP).
            if widths is not None and len(widths) == 0:
                raise ValueError(
                    f"gppo: {name} needs at least one hidden layer (a DSPP's sigma points act "
                    f"on it), got []; omit it for the default (act_dim,)"
                )
