"""How a study's trained models are evaluated (episodes, periodic evaluations, action modes,
the evaluation grid) and how often its runs save their resumable state."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Annotated, Any, Self

from pydantic import Field, StrictBool, StrictStr, field_validator, model_validator

from gppo.choices import ActionMode
from gppo.envs.perturbations import SCALE_AXES, scaled
from gppo.spec.sections import Count, FieldError, Section, check_distinct, optional_distinct

#: A perturbation's scale on the grid: a positive, finite number.
Scale = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]


class EvaluationSpec(Section):
    """How trained models are evaluated."""

    episodes: Count = 100
    """Episodes of the final evaluation, on each evaluation perturbation."""
    every: Count | None = None
    """Env steps between periodic evaluations during training; ``null``: final only."""
    periodic_episodes: Count = 10
    """Episodes of each periodic evaluation, on each evaluation perturbation."""
    deterministic: StrictBool = True
    """Act with the policy's mean action (``true``) or sample from the policy; the short form
    of ``modes: [mean]`` and ``modes: [sampled]``."""
    modes: tuple[ActionMode, ...] | None = None
    """The action modes of the final evaluation, each a whole evaluation of its own
    (``episodes`` on every evaluation perturbation): ``mean`` (the mean action), ``sampled``
    (a draw as the policy samples in training), ``authors`` (a draw by the GPPO authors'
    sampler; a Gaussian policy's draw is ``sampled``). The first is the study's headline mode:
    periodic evaluations, the evaluation grid and the report's main tables use it. Default:
    ``[mean]``, or ``[sampled]`` with ``deterministic: false``."""

    @model_validator(mode="before")
    @classmethod
    def _one_form(cls, data: Any) -> Any:
        # One spelling per meaning: a single mode is stored as ``deterministic``, so that a
        # study that lists it has the hash of one that says ``deterministic`` (or neither).
        if not isinstance(data, Mapping) or "modes" not in data:
            return data
        if "deterministic" in data:
            raise FieldError(
                "give the action modes in modes, or deterministic, not both", ("deterministic",)
            )
        modes = data["modes"]
        single = {("mean",): True, ("sampled",): False}
        if isinstance(modes, list | tuple) and tuple(modes) in single:
            rest = {k: v for k, v in data.items() if k != "modes"}
            return {**rest, "deterministic": single[tuple(modes)]}
        return data

    @field_validator("modes")
    @classmethod
    def _distinct_modes(cls, modes: tuple[str, ...] | None) -> tuple[str, ...] | None:
        return optional_distinct(modes, "action mode, or leave the key out")

    @property
    def action_modes(self) -> tuple[ActionMode, ...]:
        """The final evaluation's modes, the headline first."""
        if self.modes is not None:
            return self.modes
        return ("mean",) if self.deterministic else ("sampled",)

    def hashed(self) -> dict[str, Any]:
        """The section as JSON data, as a run's hash and a report's provenance take it:
        without ``modes`` where the study leaves it out, so that studies written before it
        existed keep their hashes."""
        data = self.model_dump(mode="json")
        if data["modes"] is None:
            del data["modes"]
        return data


class GridSpec(Section):
    """An evaluation grid over dynamics parameters: every trained model of the grid's
    environments is also evaluated at every combination of the listed scales (robust-RL
    benchmarks' protocol: the report gives the worst case over the grid and its mean).

    ``{gravity: [0.5, 1, 2], mass: [0.5, 1, 2]}`` is 9 points; a scale of 1 leaves that
    parameter nominal. Each point gets ``episodes`` episodes, usually far fewer than the final
    evaluation's (36 points x 100 Walker2d-v5 episodes would be millions of env steps).
    """

    gravity: tuple[Scale, ...] | None = None
    """Scales of the default gravity vector."""
    mass: tuple[Scale, ...] | None = None
    """Scales of every body's mass and inertia (MuJoCo tasks only)."""
    friction: tuple[Scale, ...] | None = None
    """Scales of every geom's friction coefficients (MuJoCo tasks only)."""
    episodes: Count = 10
    """Evaluation episodes at each grid point."""
    environments: tuple[StrictStr, ...] | None = None
    """The study's environments evaluated on the grid; default: all of them."""

    @field_validator("gravity", "mass", "friction")
    @classmethod
    def _values(cls, values: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if values is None:
            return None
        if not values:
            raise FieldError("list at least one scale (1 for the nominal value)")
        check_distinct([float(v) for v in values], lambda i: (i,))
        return tuple(float(v) for v in values)

    @field_validator("environments")
    @classmethod
    def _distinct_envs(cls, envs: tuple[str, ...] | None) -> tuple[str, ...] | None:
        return optional_distinct(envs, "environment, or leave the key out for all")

    @model_validator(mode="after")
    def _some_axis(self) -> Self:
        if not self.axes:
            raise FieldError(f"give at least one parameter to vary: {', '.join(SCALE_AXES)}")
        return self

    @property
    def axes(self) -> dict[str, tuple[float, ...]]:
        """The parameters varied and their scales, in the order gravity, mass, friction."""
        return {a: v for a in SCALE_AXES if (v := getattr(self, a)) is not None}

    def points(self) -> list[tuple[str, dict[str, float]]]:
        """Every grid point (the product of the axes, first axis outermost): its perturbation's
        canonical string (``gravity=0.5,friction=2``; ``nominal`` where all scales are 1)
        and its scale per axis."""
        axes = self.axes
        combos = itertools.product(*axes.values())
        return [
            (str(scaled(scales)), scales)
            for scales in (dict(zip(axes, combo, strict=True)) for combo in combos)
        ]

    def covers(self, env_id: str) -> bool:
        """Whether ``env_id``'s models are evaluated on the grid."""
        return self.environments is None or env_id in self.environments


class CheckpointSpec(Section):
    """How often each run saves its resumable training state (``<output>/states/``), so that a
    killed or preempted study continues its unfinished runs where they were, bit for bit."""

    every: Count | None = 50_000
    """Env steps between saves (at the first update boundary after each); ``null``: never."""
    seconds: Annotated[float, Field(gt=0)] | None = 300.0
    """Also save when this much training time has passed since the last save; ``null``: by
    steps only."""
