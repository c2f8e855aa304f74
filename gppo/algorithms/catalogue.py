"""The algorithms' config classes by name, importable without torch.

A study file's checks need each algorithm's hyperparameters (their names, types and ranges) but
none of its torch code: :func:`config_entry` gives an algorithm's frozen config class and
default number of parallel envs, and :meth:`ConfigEntry.make_config` checks overrides against
the config's fields (an unknown name or a value of the wrong type is a :class:`UsageError`).
``gppo.algorithms.registry`` adds what trains them.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gppo.algorithms.ddpg_config import DDPGConfig
from gppo.algorithms.gppo_config import GPPOConfig
from gppo.algorithms.ppo_config import PPOConfig
from gppo.errors import UsageError


@dataclass(frozen=True)
class ConfigEntry:
    """One algorithm's hyperparameters.

    Attributes:
        name: registry key (``ppo``).
        config_cls: its frozen config dataclass.
        default_num_envs: parallel envs when the caller does not say.
    """

    name: str
    config_cls: type[Any]
    default_num_envs: int

    def make_config(self, overrides: Mapping[str, Any] | None = None) -> Any:
        """The default config with ``overrides`` applied and checked."""
        overrides = dict(overrides or {})
        fields = {f.name: f for f in dataclasses.fields(self.config_cls)}
        hints = typing.get_type_hints(self.config_cls)
        values: dict[str, Any] = {}
        for key, value in overrides.items():
            if key not in fields:
                close = difflib.get_close_matches(key, list(fields), n=3)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise UsageError(f"{self.name} has no hyperparameter {key!r}{hint}")
            values[key] = _coerce(f"{self.name}.{key}", value, hints[key])
        try:
            return self.config_cls(**values)
        except ValueError as err:
            raise UsageError(str(err)) from None


def _coerce(where: str, value: Any, hint: Any) -> Any:
    """Check ``value`` against a config field's type, converting lists to tuples and ints to
    floats where the field wants them; anything else of the wrong type is a UsageError."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(where, value, arg)
            except UsageError as err:
                errors.append(str(err))
        raise UsageError(errors[0])
    if origin is typing.Literal:
        if value not in args:
            raise UsageError(f"{where} must be one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise UsageError(f"{where} must be a list, got {value!r}")
        return tuple(_coerce(where, v, args[0]) for v in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise UsageError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UsageError(f"{where} must be a number, got {value!r}")
        if not math.isfinite(value):  # a NaN passes every range check, and trains a NaN policy
            raise UsageError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise UsageError(f"{where} must be a string, got {value!r}")
        return value
    raise UsageError(f"{where}: unsupported field type {hint}")


CONFIGS: dict[str, ConfigEntry] = {
    "ppo": ConfigEntry("ppo", PPOConfig, 8),
    "ddpg": ConfigEntry("ddpg", DDPGConfig, 1),
    "gppo": ConfigEntry("gppo", GPPOConfig, 8),
}


def config_entry(name: str) -> ConfigEntry:
    """The config of the algorithm called ``name``; a UsageError lists the known ones."""
    try:
        return CONFIGS[name]
    except KeyError:
        raise UsageError(
            f"unknown algorithm {name!r} (known: {', '.join(sorted(CONFIGS))})"
        ) from None


def hashed_config(name: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` (a resolved config of algorithm ``name`` as a dict) as a run's content hash
    covers it: without the fields its config class added after runs had been recorded
    (``ADDED_LATER``) where they hold the value that computes as those runs did."""
    later: Mapping[str, Any] = getattr(config_entry(name).config_cls, "ADDED_LATER", {})
    return {k: v for k, v in config.items() if not (k in later and later[k] == v)}
