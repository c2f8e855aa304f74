"""What every section of a study file shares: frozen models with known keys, and errors that
point below the field that raised them (so the loader can name the exact line)."""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Mapping
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictInt,
    StrictStr,
    field_validator,
    model_validator,
)

from gppo.algorithms.budget import Budget
from gppo.algorithms.catalogue import config_entry
from gppo.envs.make import check_env_id
from gppo.envs.perturbations import parse_perturbation
from gppo.errors import UsageError

#: A location in the study data: mapping keys and sequence indices, outermost first.
Loc = tuple[str | int, ...]


def _integral(value: Any) -> Any:
    """``1e5`` -> ``100000``: budgets are often written in exponent form."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


#: A positive integer: ``5`` or ``1e5``, but not ``true``, ``"5"`` or ``2.5``.
Count = Annotated[StrictInt, BeforeValidator(_integral), Field(gt=0)]


def _registered_algorithm(name: str) -> str:
    config_entry(name)  # a UsageError names the known ones
    return name


def _registered_env(env_id: str) -> str:
    check_env_id(env_id)
    return env_id


#: A registered algorithm's name (``gppo``, ``ppo``, ``ddpg``).
AlgorithmName = Annotated[StrictStr, AfterValidator(_registered_algorithm)]
#: A registered Gymnasium id with a Box action space.
EnvId = Annotated[StrictStr, AfterValidator(_registered_env)]


#: An item of a list field.
T = TypeVar("T")


class FieldError(UsageError):
    """A validation error whose culprit lies below the field that raised it.

    Attributes:
        path: keys and indices from the validated field to the culprit, e.g. ``("lr",)`` for an
            overrides validator; the loader appends it to pydantic's location to find the line.
    """

    def __init__(self, message: str, path: Loc = ()) -> None:
        super().__init__(message)
        self.path = path


class Section(BaseModel):
    """A frozen mapping of known keys; an unknown key is an error that suggests the right one."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            allowed = list(cls.model_fields)
            for key in data:
                if key not in allowed:
                    close = difflib.get_close_matches(str(key), allowed, n=1)
                    known = f"known: {', '.join(allowed)}"
                    hint = f"did you mean {close[0]!r}?" if close else known
                    raise FieldError(f"unknown key {key!r} ({hint})", (str(key),))
        return data


def check_distinct(values: list[Any], path: Callable[[int], Loc]) -> None:
    """Raise at the first repeated value; ``path(i)`` is item ``i``'s location below the field."""
    for i, value in enumerate(values):
        if value in values[:i]:
            raise FieldError(f"{value!r} is listed twice", path(i))


def optional_distinct(values: tuple[T, ...] | None, what: str) -> tuple[T, ...] | None:
    """An optional list field's check: left out (``None``) is fine, listed means at least one
    item (``what`` says what to list, or that the key can be left out) and no item twice."""
    if values is not None:
        if not values:
            raise FieldError(f"list at least one {what}")
        check_distinct(list(values), lambda i: (i,))
    return values


def seed_list(seeds: Any, limit: int) -> Any:
    """A seeds field's value before validation: a count N becomes ``[0, ..., N-1]``; a list
    passes through (its items are checked by the field's type)."""
    if isinstance(seeds, list | tuple):
        return seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int):
        raise ValueError(f"write a count (3) or a list of seeds ([0, 1, 2]), got {seeds!r}")
    if not 0 < seeds <= limit:
        raise ValueError(
            f"a seed count must be between 1 and {limit}, got {seeds} "
            "(or list the seeds: [0, 1, 2])"
        )
    return list(range(seeds))


def distinct_seeds(seeds: tuple[int, ...]) -> tuple[int, ...]:
    """A validated seeds field: at least one, none twice."""
    if not seeds:
        raise ValueError("list at least one seed, or give a count")
    check_distinct(list(seeds), lambda i: (i,))
    return seeds


def canonical_perturbations(texts: tuple[str, ...]) -> tuple[str, ...]:
    """Perturbation strings in canonical form, at least one, none twice (in any spelling)."""
    if not texts:
        raise FieldError("list at least one perturbation (nominal for the unchanged dynamics)")
    canonical: list[str] = []
    for i, text in enumerate(texts):
        try:
            form = str(parse_perturbation(text))
        except UsageError as err:
            raise FieldError(str(err), (i,)) from None
        if form in canonical:
            raise FieldError(f"{text!r} is listed twice (as {form!r})", (i,))
        canonical.append(form)
    return tuple(canonical)


#: A study's name or an entry's label: it names folders, runs and table rows.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


def identifier(value: str, limit: int, names: str) -> str:
    """``value`` if it is 1 to ``limit`` letters, digits, ``_ - .`` starting with a letter or a
    digit (it names ``names``: files, runs, rows); else a ValueError saying so."""
    if _NAME.fullmatch(value) and len(value) <= limit:
        return value
    raise ValueError(
        f"must be 1-{limit} letters, digits, '_', '-' or '.', starting with a letter or a "
        f"digit (it names {names}), got {value!r}"
    )


def budget_of(steps: int | None, episodes: int | None) -> Budget:
    """The budget a section gives in env steps or in episodes (its validator has checked that
    exactly one of them is given)."""
    if episodes is not None:
        return Budget(episodes, "episodes")
    assert steps is not None  # the section's validator guarantees one of the two
    return Budget(steps, "steps")


class SeededSection(Section):
    """A section with ``seeds``: a count N (seeds 0..N-1) or a list of distinct seeds, at most
    :attr:`max_seeds` of them (:func:`seed_list`, :func:`distinct_seeds`)."""

    max_seeds: ClassVar[int]

    @field_validator("seeds", mode="before", check_fields=False)
    @classmethod
    def _seed_count(cls, seeds: Any) -> Any:
        return seed_list(seeds, cls.max_seeds)

    @field_validator("seeds", check_fields=False)
    @classmethod
    def _distinct_seeds(cls, seeds: tuple[int, ...]) -> tuple[int, ...]:
        return distinct_seeds(seeds)
