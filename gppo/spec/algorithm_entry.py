"""One algorithm entry of a study file: the algorithm, its label, preset, overrides and
included tuned values, resolved into the config a run trains with."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Self

from pydantic import Field, StrictStr, ValidationInfo, field_validator, model_validator

from gppo.algorithms.catalogue import ConfigEntry, config_entry
from gppo.algorithms.presets import preset_envs, preset_overrides
from gppo.errors import UsageError
from gppo.spec.sections import AlgorithmName, FieldError, Loc, Section, identifier
from gppo.spec.study_file import StudyFileError, parse_yaml, read_text


class AlgorithmSpec(Section):
    """One algorithm of the grid with its hyperparameters."""

    name: AlgorithmName
    """A registered algorithm: ``gppo``, ``ppo`` or ``ddpg``."""
    label: StrictStr | None = None
    """What the study calls this entry in run names, tables and figures (default: ``name``):
    with labels, one algorithm can be listed several times under different overrides, say
    the rows of an ablation. Letters, digits, ``_ - .``."""
    include: StrictStr | None = None
    """A file of overrides written by ``gppo-study tune --export`` (relative to the study
    file); its tuned values go on top of this entry's ``overrides`` (the search started from
    them, so a tuned value must not be silently replaced by the one it was tuned from)."""
    preset: StrictStr | None = None
    """A named set of hyperparameters per environment (``gppo.algorithms.presets``), applied
    on top of the defaults and under ``overrides``: ``authors`` runs GPPO and PPO as the GPPO
    paper's code did. Every environment of the study must be one the preset covers."""
    overrides: dict[StrictStr, Any] = Field(default_factory=dict)
    """Hyperparameters by config field name, applied on top of the defaults (and preset)."""
    env_overrides: dict[StrictStr, dict[StrictStr, Any]] = Field(default_factory=dict)
    """Per environment id: hyperparameters applied on top of ``overrides`` for that env only."""

    @field_validator("label")
    @classmethod
    def _safe_label(cls, label: str | None) -> str | None:
        return None if label is None else identifier(label, 60, "runs and table rows")

    @property
    def key(self) -> str:
        """How the study tells this entry apart: its ``label``, or its ``name`` without one."""
        return self.label or self.name

    @model_validator(mode="before")
    @classmethod
    def _included(cls, data: Any, info: ValidationInfo) -> Any:
        if not isinstance(data, Mapping) or data.get("include") is None:
            return data
        base = (info.context or {}).get("base", Path("."))
        included = read_overrides(base / str(data["include"]), str(data.get("name")))
        return {**data, "overrides": {**dict(data.get("overrides") or {}), **included}}

    @model_validator(mode="after")
    def _valid_configs(self) -> Self:
        entry = config_entry(self.name)
        if self.preset is not None:
            try:
                preset_envs(self.preset, self.name)
            except UsageError as err:
                raise FieldError(str(err), ("preset",)) from None
            return self  # checked per env with the preset under it (StudySpec)
        _check_overrides(entry, {}, self.overrides, ("overrides",))
        for env_id, extra in self.env_overrides.items():
            _check_overrides(entry, self.overrides, extra, ("env_overrides", env_id))
        return self

    def check_env(self, env_id: str) -> None:
        """Refuse (a FieldError located in this entry) a preset that does not cover ``env_id``,
        or overrides that do not build on top of it."""
        if self.preset is None:
            return
        try:
            preset = preset_overrides(self.preset, self.name, env_id)
        except UsageError as err:
            raise FieldError(str(err), ("preset",)) from None
        entry = config_entry(self.name)
        _check_overrides(entry, preset, self.overrides, ("overrides",))
        extra = self.env_overrides.get(env_id, {})
        _check_overrides(entry, {**preset, **self.overrides}, extra, ("env_overrides", env_id))

    def merged_overrides(self, env_id: str) -> dict[str, Any]:
        """Everything this entry sets for ``env_id``: preset < overrides < env's."""
        return {
            **preset_overrides(self.preset, self.name, env_id),
            **self.overrides,
            **self.env_overrides.get(env_id, {}),
        }

    def config(self, env_id: str) -> Any:
        """The resolved frozen config dataclass for ``env_id``: defaults < preset < overrides <
        env's."""
        return config_entry(self.name).make_config(self.merged_overrides(env_id))


def _check_overrides(
    entry: ConfigEntry, base: Mapping[str, Any], layer: Mapping[str, Any], where: Loc
) -> None:
    """Build ``entry``'s config from ``base`` then ``layer``; on failure name the culprit key.

    ``base`` is already known to be valid, so a key of ``layer`` that fails on top of it alone is
    the culprit; when only the combination fails, the whole ``layer`` is.
    """
    try:
        entry.make_config({**base, **layer})
    except UsageError as err:
        for key, value in layer.items():
            try:
                entry.make_config({**base, key: value})
            except UsageError as single:
                raise FieldError(str(single), (*where, key)) from None
        raise FieldError(str(err), where) from None


def read_overrides(path: Path, algorithm: str) -> dict[str, Any]:
    """The ``overrides`` of an exported file (``gppo-study tune --export``) for ``algorithm``.

    Raises:
        FieldError: at ``include``, for a missing or invalid file, or one written for another
            algorithm.
    """
    where: Loc = ("include",)
    try:
        data, _ = parse_yaml(read_text(path, str(path)), str(path))
    except StudyFileError as err:
        raise FieldError(str(err), where) from None
    if not isinstance(data, Mapping) or not isinstance(data.get("overrides"), Mapping):
        raise FieldError(f"{path}: not an overrides file (algorithm:, overrides:)", where)
    if data.get("algorithm") != algorithm:
        raise FieldError(
            f"{path}: holds overrides for {data.get('algorithm')!r}, not {algorithm!r}", where
        )
    return dict(data["overrides"])
