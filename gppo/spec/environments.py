"""A study file's environments with their budgets, and its perturbations: the dynamics
trained under and evaluated under."""

from __future__ import annotations

from typing import Self

from pydantic import StrictStr, field_validator, model_validator

from gppo.algorithms.budget import Budget
from gppo.spec.sections import Count, EnvId, FieldError, Section, budget_of, canonical_perturbations


class EnvironmentSpec(Section):
    """One environment of the grid and the training budget on it."""

    id: EnvId
    """A registered Gymnasium id with a Box action space, e.g. ``Walker2d-v5``."""
    steps: Count | None = None
    """Training budget in env steps, summed over the parallel envs (give this or ``episodes``)."""
    episodes: Count | None = None
    """Training budget in completed episodes, as the GPPO paper counts (10k on Walker2d)."""
    num_envs: Count | None = None
    """Parallel envs; default: the algorithm's own (8 for PPO and GPPO, 1 for DDPG)."""

    @model_validator(mode="after")
    def _one_budget(self) -> Self:
        if self.steps is not None and self.episodes is not None:
            raise FieldError("give the budget in steps or in episodes, not both", ("episodes",))
        if self.steps is None and self.episodes is None:
            raise FieldError("a training budget is required: give steps or episodes")
        return self

    @property
    def budget(self) -> Budget:
        """The training budget as the engine takes it."""
        return budget_of(self.steps, self.episodes)


class PerturbationsSpec(Section):
    """Dynamics variants: each training variant is a grid axis; every trained model is then
    evaluated on each evaluation variant (how robustness under modified gravity is measured).

    Entries are perturbation strings (``nominal``, ``gravity=0.5``, ``gravity=moon,mass=1.2``;
    grammar in :mod:`gppo.envs.perturbations`), stored in their canonical form.
    """

    train: tuple[StrictStr, ...] = ("nominal",)
    """Dynamics to train under; each is one more grid axis value."""
    evaluate: tuple[StrictStr, ...] = ("nominal",)
    """Dynamics every trained model is evaluated under."""

    @field_validator("train", "evaluate")
    @classmethod
    def _canonical(cls, texts: tuple[str, ...]) -> tuple[str, ...]:
        return canonical_perturbations(texts)
