"""What every section of a study file shares: frozen models with known keys, and errors that
point below the field that raised them (so the loader can name the exact line)."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictInt, model_validator

from gppo.errors import UsageError

#: A location in the study data: mapping keys and sequence indices, outermost first.
Loc = tuple[str | int, ...]


def _integral(value: Any) -> Any:
    """``1e5`` -> ``100000``: budgets are often written in exponent form."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


#: A positive integer: ``5`` or ``1e5``, but not ``true``, ``"5"`` or ``2.5``.
Count = Annotated[StrictInt, BeforeValidator(_integral), Field(gt=0)]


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
