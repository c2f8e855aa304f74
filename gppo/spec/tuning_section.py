"""The ``tuning`` section of a study file: what to tune, over which space, and how.

::

    tuning:
      algorithm: ppo                  # a registered algorithm
      env: InvertedPendulum-v5        # a Gymnasium id
      steps: 20000                    # budget per trial and seed (or episodes: N)
      seeds: 2                        # each trial is scored on seeds 0, 1 (or a list)
      trials: 25
      space:
        lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
        epochs: {type: int, low: 3, high: 10}
        hidden: {type: categorical, choices: [[64, 64], [128, 128]]}
      sampler: {kind: tpe, seed: 0}   # or random
      pruner: {kind: median}          # successive_halving, hyperband, none
      objective: mean                 # of the final evaluation return over the seeds; or iqm

Everything is checked when the file is loaded, against the engine: each parameter must be a
hyperparameter of the algorithm and each bound and choice a valid value of it, so a bad space
fails before any trial starts. The trials start from the study's own overrides for that
algorithm and env when the study lists the algorithm, else from the algorithm's defaults.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Annotated, Any, ClassVar, Literal, Self

from pydantic import (
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    field_validator,
    model_validator,
)

from gppo.algorithms.budget import Budget
from gppo.algorithms.catalogue import config_entry
from gppo.envs.perturbations import parse_perturbation
from gppo.errors import UsageError
from gppo.spec.optuna_journal import is_journal, journal_path_problem
from gppo.spec.sections import (
    AlgorithmName,
    Count,
    EnvId,
    FieldError,
    Section,
    SeededSection,
    budget_of,
    canonical_perturbations,
    check_distinct,
)

#: A number where a float is expected: ``3``, ``0.5`` or ``1e-3`` (not ``true``).
Number = StrictInt | StrictFloat


class FloatParam(Section):
    """A real-valued hyperparameter drawn from ``[low, high]``."""

    type: Literal["float"]
    low: Number
    """Smallest value (inclusive)."""
    high: Number
    """Largest value (inclusive)."""
    log: StrictBool = False
    """Draw uniformly in log space (learning rates); needs ``low > 0``."""
    step: Number | None = None
    """Discretisation step (values ``low + k * step``); not with ``log``."""

    @model_validator(mode="after")
    def _valid_range(self) -> Self:
        _check_range(self.low, self.high, self.log)
        if self.step is not None:
            if self.log:
                raise FieldError("give log or step, not both", ("step",))
            if self.step <= 0:
                raise FieldError(f"must be positive, got {self.step}", ("step",))
        if not all(math.isfinite(v) for v in (self.low, self.high)):
            raise FieldError("bounds must be finite numbers", ("low",))
        return self

    @property
    def bounds(self) -> tuple[Any, ...]:
        return (float(self.low), float(self.high))


class IntParam(Section):
    """An integer hyperparameter drawn from ``[low, high]``."""

    type: Literal["int"]
    low: StrictInt
    """Smallest value (inclusive)."""
    high: StrictInt
    """Largest value (inclusive)."""
    log: StrictBool = False
    """Draw uniformly in log space; needs ``low > 0``."""
    step: Annotated[StrictInt, Field(gt=0)] = 1
    """Values ``low + k * step``; must be 1 with ``log``."""

    @model_validator(mode="after")
    def _valid_range(self) -> Self:
        _check_range(self.low, self.high, self.log)
        if self.log and self.step != 1:
            raise FieldError("a log-scale int takes no step (Optuna needs step 1)", ("step",))
        return self

    @property
    def bounds(self) -> tuple[Any, ...]:
        return (self.low, self.high)


class CategoricalParam(Section):
    """A hyperparameter chosen among listed values (numbers, strings, booleans, lists)."""

    type: Literal["categorical"]
    choices: tuple[Any, ...] = Field(min_length=1)
    """The values; lists (network widths) are allowed."""

    @field_validator("choices")
    @classmethod
    def _distinct(cls, choices: tuple[Any, ...]) -> tuple[Any, ...]:
        check_distinct(list(choices), lambda i: (i,))
        return choices

    @property
    def bounds(self) -> tuple[Any, ...]:
        return self.choices


def _check_range(low: float, high: float, log: bool) -> None:
    if low > high:
        raise FieldError(f"low ({low}) is greater than high ({high})", ("low",))
    if log and low <= 0:
        raise FieldError(f"a log scale needs low > 0, got {low}", ("low",))


Param = Annotated[FloatParam | IntParam | CategoricalParam, Field(discriminator="type")]
#: The most seeds one trial may train on (each is a whole training run).
MAX_TRIAL_SEEDS = 100
SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "successive_halving", "hyperband", "none")


class SamplerSpec(Section):
    """How Optuna proposes trials."""

    kind: Literal["tpe", "random"] = "tpe"
    """``tpe`` (Bayesian optimisation, Optuna's default) or ``random``."""
    seed: Annotated[StrictInt, Field(ge=0)] = 0
    """Seeds the sampler: the same seed and budget give the same suggestions."""
    startup_trials: Count = 10
    """TPE: trials drawn at random before the model takes over (Optuna's default, 10)."""


class PrunerSpec(Section):
    """How Optuna stops unpromising trials early, from the periodic evaluation returns."""

    kind: Literal["median", "successive_halving", "hyperband", "none"] = "median"
    """``median``: stop a trial whose value is below the median of earlier trials at the same
    evaluation; ``successive_halving``, ``hyperband``; ``none``."""
    startup_trials: Annotated[StrictInt, Field(ge=0)] = 5
    """Median: trials that finish before any is pruned."""
    warmup_evaluations: Annotated[StrictInt, Field(ge=0)] = 0
    """Median: evaluations of a trial before it may be pruned."""


class TuningSpec(SeededSection):
    """One hyperparameter search: algorithm x env, a space, a trial budget and how to score."""

    max_seeds: ClassVar[int] = MAX_TRIAL_SEEDS

    algorithm: AlgorithmName
    """A registered algorithm: ``gppo``, ``ppo`` or ``ddpg``."""
    env: EnvId
    """The Gymnasium id every trial trains on."""
    perturbation: StrictStr = "nominal"
    """Training dynamics of every trial."""
    steps: Count | None = None
    """Budget per trial and seed in env steps (give this or ``episodes``)."""
    episodes: Count | None = None
    """Budget per trial and seed in episodes."""
    num_envs: Count | None = None
    """Parallel envs; default: the algorithm's own."""
    seeds: tuple[Annotated[StrictInt, Field(ge=0)], ...] = (0,)
    """A count N (seeds 0..N-1) or a list: the seeds each trial trains and is scored on."""
    trials: Count
    """Trials in all, counted across reruns: a rerun only runs the ones still missing."""
    space: dict[StrictStr, Param] = Field(min_length=1)
    """Hyperparameters to search, by config field name."""
    start_from: tuple[dict[StrictStr, Any], ...] = ()
    """Trials to run first, before the sampler's own (known-good settings, the defaults):
    each a mapping of some or all of the space's parameters."""
    sampler: SamplerSpec = Field(default_factory=SamplerSpec)
    pruner: PrunerSpec = Field(default_factory=PrunerSpec)
    objective: Literal["mean", "iqm"] = "mean"
    """The score of a trial: the mean over its seeds of the final evaluation return (averaged
    over ``evaluate``), or their interquartile mean."""
    evaluate: tuple[StrictStr, ...] = ("nominal",)
    """Dynamics the objective is evaluated under (the study's ``evaluation`` section says how
    many episodes, and how often during training: the pruner's intermediate values)."""
    storage: StrictStr | None = None
    """An Optuna storage: a SQLAlchemy URL (``sqlite:///path/optuna.db``) or a journal file's
    path (``runs/x/optuna.journal``, relative to the working directory); default
    ``<output>/optuna.db``, or ``<output>/optuna.journal`` for more than 2 workers
    (:mod:`gppo.spec.optuna_journal`)."""

    @field_validator("perturbation")
    @classmethod
    def _canonical_one(cls, text: str) -> str:
        return str(parse_perturbation(text))

    @field_validator("evaluate")
    @classmethod
    def _canonical(cls, texts: tuple[str, ...]) -> tuple[str, ...]:
        return canonical_perturbations(texts)

    @field_validator("storage")
    @classmethod
    def _url_or_journal(cls, url: str | None) -> str | None:
        if url is not None and is_journal(url) and (problem := journal_path_problem(url)):
            raise ValueError(f"{url!r} {problem}")
        return url

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (self.steps is None) == (self.episodes is None):
            raise FieldError("give the budget per trial in steps or in episodes (one of them)")
        self.check_space({})
        for i, start in enumerate(self.start_from):
            for name, value in start.items():
                if name not in self.space:
                    raise FieldError(
                        f"{name!r} is not a parameter of the space ({', '.join(self.space)})",
                        ("start_from", i, name),
                    )
                if not _in_space(self.space[name], value):
                    raise FieldError(
                        f"{value!r} lies outside the space of {name!r}", ("start_from", i, name)
                    )
        return self

    def check_space(self, base: dict[str, Any]) -> None:
        """Check every bound and choice of the space as a value of the algorithm's config,
        on top of ``base`` (the overrides trials start from).

        Raises:
            FieldError: at ``space.<name>`` for an unknown hyperparameter, or at the bound or
                choice the config refuses (a float range on an integer field, ...).
        """
        entry = config_entry(self.algorithm)
        fields = [f.name for f in dataclasses.fields(entry.config_cls)]
        for name, param in self.space.items():
            if name not in fields:
                close = difflib.get_close_matches(name, fields, n=3)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise FieldError(
                    f"{self.algorithm} has no hyperparameter {name!r}{hint}", ("space", name)
                )
            keys: tuple[str | int, ...]
            for j, value in enumerate(param.bounds):
                keys = (
                    ("choices", j) if isinstance(param, CategoricalParam) else (("low", "high")[j],)
                )
                try:
                    entry.make_config({**base, name: value})
                except UsageError as err:
                    raise FieldError(str(err), ("space", name, *keys)) from None

    @property
    def budget(self) -> Budget:
        """The training budget of each trial and seed."""
        return budget_of(self.steps, self.episodes)


def _in_space(param: FloatParam | IntParam | CategoricalParam, value: Any) -> bool:
    if isinstance(param, CategoricalParam):
        return value in param.choices
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    if isinstance(param, IntParam) and not isinstance(value, int):
        return False
    return bool(param.low <= value <= param.high)
