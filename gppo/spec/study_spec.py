"""The study file: its schema as frozen pydantic models, and the loader that reads and checks it.

A study file is one YAML mapping (annotated example: ``studies/quickstart.yaml``)::

    name: quickstart                 # names the output folder and the MLflow experiment
    seeds: 3                         # seeds 0, 1, 2; or a list: [0, 7, 42]
    algorithms: [{name: ppo, overrides: {hidden: [64, 64]}}]
    environments: [{id: InvertedPendulum-v5, steps: 30000}]
    perturbations: {train: [nominal], evaluate: [nominal, gravity=0.5]}
    evaluation: {episodes: 20}
    executor: {kind: local, workers: 2}

Everything is validated when the file is loaded, against the engine itself: algorithm names and
hyperparameters through the registry, env ids through Gymnasium's registry, perturbations by
parsing them and applying them to a freshly made env. So a typo fails at once, not hours into a
study, and nothing is started or written before the whole file is valid.

An error is one line, ``<file>:<line>: <dotted.field.path>: <what is wrong>``. The loader reads
the YAML as data only: a safe loader that refuses every explicit tag (``!!python/object``,
``!custom``, even ``!!str``), so a study file cannot run code or build objects.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, ClassVar, Self

import gymnasium as gym
import yaml
from pydantic import (
    Field,
    PrivateAttr,
    StrictBool,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from gppo.arithmetic import Mode
from gppo.envs.make import make_env
from gppo.envs.perturbations import apply_perturbation, parse_perturbation, scaled
from gppo.envs.simulation import check_simulates
from gppo.errors import UsageError
from gppo.seeds import MAX_SEED
from gppo.spec.algorithm_entry import AlgorithmSpec
from gppo.spec.environments import EnvironmentSpec, PerturbationsSpec
from gppo.spec.evaluation import CheckpointSpec, EvaluationSpec, GridSpec
from gppo.spec.executors import EXECUTOR_KINDS, ExecutorSpec, LocalExecutor
from gppo.spec.sections import (
    FieldError,
    Loc,
    SeededSection,
    check_distinct,
    identifier,
)
from gppo.spec.study_file import StudyFileError, dotted, line_of, one_line, read_study, shown
from gppo.spec.tuning_section import TuningSpec
from gppo.uris import check_syntax, in_memory_sqlite, redact

#: At most this many seeds: a count is expanded into a list when the file is loaded.
MAX_SEEDS = 1000
#: MLflow store schemes a study may name. File stores (``./mlruns``, ``file:``) raise since
#: MLflow 3.13 (docs/design.md), so they are refused here rather than when the runner starts.
TRACKING_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql", "http", "https", "databricks")


# ---------------------------------------------------------------------------------------------
# The schema
# ---------------------------------------------------------------------------------------------


#: A scale of a dynamics parameter: a finite positive number (``0.5``, ``2``).


#: Fields whose value is a discriminated union: pydantic puts the tag into error locations
#: (``executor.ray.address``, ``tuning.space.lr.float.low``); the loader drops it to match the
#: file. ``*`` stands for any key (a search-space parameter's name).
_UNION_FIELDS: tuple[Loc, ...] = (("executor",), ("tuning", "space", "*"))


class StudySpec(SeededSection):
    """A whole study: the grid of seeds x algorithms x environments x training perturbations.

    Validating one makes each environment once (to check its action space and that every
    perturbation applies to it); nothing is started or written.
    """

    max_seeds: ClassVar[int] = MAX_SEEDS

    name: StrictStr
    """Identifier of the study: letters, digits, ``_ - .``; names its folder and experiment."""
    tracking: StrictStr | None = None
    """MLflow tracking URI; default: ``sqlite:///<output>/mlflow.db`` (nothing to start)."""
    output: Path
    """Folder for the study's files, relative to the working directory (``~`` is the home
    folder); default ``runs/<name>``."""
    seeds: tuple[Annotated[StrictInt, Field(ge=0, le=MAX_SEED)], ...]
    """A count N (seeds 0..N-1) or a list of distinct seeds in ``[0, 2**32)``."""
    algorithms: tuple[AlgorithmSpec, ...] = Field(min_length=1)
    """The algorithms compared, each at most once."""
    environments: tuple[EnvironmentSpec, ...] = Field(min_length=1)
    """The environments, each at most once, with their budgets."""
    perturbations: PerturbationsSpec = Field(default_factory=PerturbationsSpec)
    """Training variants (a grid axis) and evaluation variants; default: nominal only."""
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    """Final and periodic evaluation settings."""
    evaluate_grid: GridSpec | None = None
    """An evaluation grid over gravity, mass and friction scales (:class:`GridSpec`): the
    worst case and mean over it are the report's robustness measures; ``null``: none."""
    checkpoint: CheckpointSpec = Field(default_factory=CheckpointSpec)
    """When runs save their resumable state (not part of a run's config hash: how often a run
    is saved does not change what it computes)."""
    system_metrics: StrictBool = True
    """Record each run's CPU, memory, disk, network and (where present) GPU use over time in
    MLflow (``system/*`` metrics, :mod:`gppo.tracking.system_metrics`); ``false``: none. Not part
    of a run's config hash."""
    executor: ExecutorSpec = Field(default_factory=LocalExecutor)
    """Where the runs run: local processes (default) or a Ray cluster."""
    arithmetic: Mode = "native"
    """The kernels every run computes with (:mod:`gppo.arithmetic`): ``native``, this CPU's
    fastest (the same digits on the same CPU kind), or ``portable``, kernels every x86-64 CPU
    with AVX2 and FMA runs alike, on one thread. Not part of a run's config hash: a study keeps
    the mode its runs were computed in (the runner refuses to add runs of the other mode)."""
    tuning: TuningSpec | None = None
    """A hyperparameter search run by ``gppo-study tune`` (:mod:`gppo.spec.tuning_section`)."""
    _source: Path | None = PrivateAttr(default=None)

    @property
    def source(self) -> Path | None:
        """The study file this spec was loaded from (``None`` for one built in code)."""
        return self._source

    def where(self, field: str) -> str:
        """``<study file>: <field>``, how an error about one of its settings begins."""
        return field if self._source is None else f"{self._source}: {field}"

    @model_validator(mode="before")
    @classmethod
    def _default_output(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and data.get("output") is None:
            # Without a valid name this default is never seen: the name's error is reported.
            return {**data, "output": Path("runs") / str(data.get("name", ""))}
        return data

    @field_validator("name")
    @classmethod
    def _safe_name(cls, name: str) -> str:
        return identifier(name, 100, "a folder and an MLflow experiment")

    @field_validator("tracking")
    @classmethod
    def _store_uri(cls, uri: str | None) -> str | None:
        if uri is None or uri == "databricks":
            return uri
        shown = repr(redact(uri))
        parsed = check_syntax(uri, "MLflow store")  # a UsageError is a ValueError: reported here
        scheme = parsed.scheme.partition("+")[0] if "://" in uri else ""
        if scheme not in TRACKING_SCHEMES:
            raise ValueError(
                f"{shown} is not an MLflow URI this study can use: write sqlite:///path/mlflow.db "
                "or http://host:port (file stores such as ./mlruns are gone since MLflow 3.13)"
            )
        if in_memory_sqlite(parsed):
            raise ValueError(
                f"{shown} is a sqlite store in memory, which keeps nothing and which each worker "
                "would see empty: write sqlite:///path/mlflow.db"
            )
        return uri

    @field_validator("output")
    @classmethod
    def _home_expanded(cls, output: Path) -> Path:
        return output.expanduser()  # "~/runs" is the home folder's, not a folder named "~"

    @field_validator("algorithms")
    @classmethod
    def _distinct_algorithms(
        cls, algorithms: tuple[AlgorithmSpec, ...]
    ) -> tuple[AlgorithmSpec, ...]:
        check_distinct(
            [a.key for a in algorithms],
            lambda i: (i, "label" if algorithms[i].label else "name"),
        )
        return algorithms

    @field_validator("environments")
    @classmethod
    def _distinct_envs(
        cls, environments: tuple[EnvironmentSpec, ...]
    ) -> tuple[EnvironmentSpec, ...]:
        check_distinct([e.id for e in environments], lambda i: (i, "id"))
        return environments

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        env_ids = [env.id for env in self.environments]
        for i, algorithm in enumerate(self.algorithms):
            for env_id in algorithm.env_overrides:
                _check_listed(env_id, env_ids, ("algorithms", i, "env_overrides", env_id))
            for env_id in env_ids:
                try:
                    algorithm.check_env(env_id)
                except FieldError as err:
                    raise FieldError(str(err), ("algorithms", i, *err.path)) from None
        grid = self.evaluate_grid
        listed = grid.environments if grid is not None and grid.environments else ()
        for k, env_id in enumerate(listed):
            _check_listed(env_id, env_ids, ("evaluate_grid", "environments", k))
        for i, env_id in enumerate(env_ids):
            # Every scale of a grid that covers the env, alone: a combination of scales the
            # env takes one by one is one it takes.
            grid_scales: list[tuple[Loc, str]] = [
                (("evaluate_grid", axis, j), str(scaled({axis: value})))
                for axis, values in (grid.axes.items() if grid and grid.covers(env_id) else ())
                for j, value in enumerate(values)
            ]
            _check_env_takes(
                env_id,
                ("environments", i, "id"),
                [
                    (("perturbations", g, j), text)
                    for g in ("train", "evaluate")
                    for j, text in enumerate(getattr(self.perturbations, g))
                ]
                + grid_scales,
            )
        if self.tuning is not None:
            tuning = self.tuning
            try:
                base = self.tuning_base()
            except UsageError as err:  # a preset that does not cover the tuned env
                raise FieldError(str(err), ("tuning", "env")) from None
            try:
                tuning.check_space(base)
            except FieldError as err:
                raise FieldError(str(err), ("tuning", *err.path)) from None
            _check_env_takes(
                tuning.env,
                ("tuning", "env"),
                [(("tuning", "perturbation"), tuning.perturbation)]
                + [(("tuning", "evaluate", j), text) for j, text in enumerate(tuning.evaluate)],
            )
        return self

    def tuning_base(self) -> dict[str, Any]:
        """The overrides tuning trials start from: the study's own for the tuned algorithm and
        env when it lists that algorithm (its unlabelled entry, or else the first), else none
        (the defaults)."""
        if self.tuning is None:
            return {}
        same = [a for a in self.algorithms if a.name == self.tuning.algorithm]
        if not same:
            return {}
        # Listed several times under labels: the unlabelled entry, or else the first.
        algorithm = next((a for a in same if a.label is None), same[0])
        return algorithm.merged_overrides(self.tuning.env)

    @property
    def tracking_uri(self) -> str:
        """``tracking``, or an embedded sqlite store in the study's folder (absolute path)."""
        if self.tracking is not None:
            return self.tracking
        return f"sqlite:///{(self.output / 'mlflow.db').resolve().as_posix()}"


def _check_listed(env_id: str, env_ids: list[str], where: Loc) -> None:
    """Refuse, at ``where``, an env id that is not one of the study's environments."""
    if env_id not in env_ids:
        raise FieldError(
            f"{env_id!r} is not one of the study's environments ({', '.join(env_ids)})", where
        )


def _check_env_takes(env_id: str, where: Loc, perturbations: list[tuple[Loc, str]]) -> None:
    """Make ``env_id`` once (``where`` locates its id) and apply every perturbation to it, as a
    run will (the env's action space is checked on the way); raise at the first that does not
    fit, at its own location."""
    try:
        env = make_env(env_id)
    except (UsageError, gym.error.Error) as err:
        raise FieldError(str(err), where) from None
    try:
        for loc, text in perturbations:
            try:
                apply_perturbation(env, env_id, parse_perturbation(text))
                check_simulates(env, f"{env_id}/{text}")
            except UsageError as err:
                raise FieldError(str(err), loc) from None
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------
# The loader
# ---------------------------------------------------------------------------------------------


def load_study(path: str | Path) -> StudySpec:
    """Read, parse and validate a study file; nothing is started or written.

    Raises:
        StudyFileError: a missing or unreadable file, invalid YAML, a refused tag, or a value
            the schema or the engine rejects; the message is one line,
            ``<file>:<line>: <dotted.field.path>: <what is wrong>``.
    """
    data, root = read_study(path)
    return validate_study(data, root, path)


def validate_study(data: dict[str, Any], root: yaml.Node, path: str | Path) -> StudySpec:
    """The spec of the study file at ``path`` whose mapping and root node
    :func:`~gppo.spec.study_file.read_study` read (``root`` gives each error its line).

    Raises:
        StudyFileError: as :func:`load_study`.
    """
    try:
        spec = StudySpec.model_validate(data, context={"base": Path(path).parent})
    except ValidationError as err:
        raise _file_error(str(path), root, err) from None
    spec._source = Path(path)
    return spec


def _file_error(file: str, root: yaml.Node, err: ValidationError) -> StudyFileError:
    """The first of pydantic's errors as a StudyFileError (all of them in ``problems``).

    An error at a location that holds a deeper error is left out: a list whose only item
    failed is also "too short", which says nothing more.
    """
    errors = err.errors()
    locs = [tuple(error["loc"]) for error in errors]
    deepest = [
        error
        for error, loc in zip(errors, locs, strict=True)
        if not any(len(other) > len(loc) and other[: len(loc)] == loc for other in locs)
    ]
    described = [_describe(error) for error in deepest]
    located = [(line_of(root, loc), dotted(loc), problem) for loc, problem in described]
    problems = tuple(one_line(file, *item) for item in located)
    return StudyFileError(file, *located[0], problems=problems)


def _describe(error: ErrorDetails) -> tuple[Loc, str]:
    """Where in the data one pydantic error lies, and what is wrong, in the study's words."""
    loc = _without_union_tags(tuple(error["loc"]))
    ctx = error.get("ctx") or {}
    cause = ctx.get("error")
    if isinstance(cause, FieldError):
        return (*loc, *cause.path), str(cause)
    if isinstance(cause, Exception):
        return loc, str(cause)
    if error["type"] == "union_tag_invalid":
        tags = ctx["expected_tags"]
        return (*loc, ctx["discriminator"].strip("'")), f"must be one of {tags}, got {ctx['tag']!r}"
    if error["type"] == "union_tag_not_found":
        kinds = ", ".join(map(repr, EXECUTOR_KINDS))
        return (*loc, ctx["discriminator"].strip("'")), f"is required (one of {kinds})"
    if error["type"] == "missing":
        return loc, "is required"
    message = re.sub(r"^\w+ should", "must", error["msg"])
    message = message.replace("valid tuple", "list").replace("valid dictionary", "mapping")
    return loc, f"{message}, got {shown(error['input'])}"


def _without_union_tags(loc: Loc) -> Loc:
    def union_above(i: int) -> bool:
        return any(
            len(field) == i and all(f in ("*", step) for f, step in zip(field, loc, strict=False))
            for field in _UNION_FIELDS
        )

    return tuple(step for i, step in enumerate(loc) if not (i and union_above(i)))
