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
study, and nothing is started or written before the whole file is valid (issue 4).

An error is one line, ``<file>:<line>: <dotted.field.path>: <what is wrong>``. The loader reads
the YAML as data only: a safe loader that refuses every explicit tag (``!!python/object``,
``!custom``, even ``!!str``), so a study file cannot run code or build objects.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import gymnasium as gym
import yaml
from pydantic import (
    Field,
    StrictBool,
    StrictInt,
    StrictStr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails

from gppo.algorithms.budget import Budget
from gppo.algorithms.registry import AlgorithmEntry, get_algorithm
from gppo.envs.make import check_env_id, make_env
from gppo.envs.perturbations import apply_perturbation, parse_perturbation
from gppo.errors import UsageError
from gppo.study.sections import Count, FieldError, Loc, Section
from gppo.study.tuning.spec import TuningSpec

#: At most this many seeds: a count is expanded into a list when the file is loaded.
MAX_SEEDS = 1000
#: Executor kinds, the discriminator values of :data:`ExecutorSpec`.
EXECUTOR_KINDS = ("local", "ray")
#: MLflow store schemes a study may name. File stores (``./mlruns``, ``file:``) raise since
#: MLflow 3.13 (DESIGN.md), so they are refused here rather than when the runner starts.
TRACKING_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql", "http", "https", "databricks")
#: The most values a study file may expand to, each alias counted where it is used: a guard
#: against alias bombs (a few lines of nested ``*refs`` that expand to billions of values).
MAX_VALUES = 100_000
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


class StudyFileError(UsageError):
    """A study file that cannot be used; the message is one line naming file, line and field.

    Attributes:
        file: the file as given to :func:`load_study`.
        line: 1-based line of the problem (``None`` when the file could not be read).
        field: dotted path of the field at fault (``algorithms.0.overrides.lr``), or ``None``.
        problem: what is wrong.
        problems: every problem found, each formatted like the message (the first is the message).
    """

    def __init__(
        self,
        file: str,
        line: int | None,
        field: str | None,
        problem: str,
        problems: tuple[str, ...] = (),
    ) -> None:
        super().__init__(_one_line(file, line, field, problem))
        self.file, self.line, self.field, self.problem = file, line, field, problem
        self.problems = problems or (str(self),)

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickled with all its fields (an executor may carry it across processes).
        return (type(self), (self.file, self.line, self.field, self.problem, self.problems))


def _one_line(file: str, line: int | None, field: str | None, problem: str) -> str:
    parts = [file if line is None else f"{file}:{line}", *([field] if field else []), problem]
    return " ".join(": ".join(parts).split())


# ---------------------------------------------------------------------------------------------
# The schema
# ---------------------------------------------------------------------------------------------


class AlgorithmSpec(Section):
    """One algorithm of the grid with its hyperparameters."""

    name: StrictStr
    """A registered algorithm: ``gppo``, ``ppo`` or ``ddpg``."""
    include: StrictStr | None = None
    """A file of overrides written by ``gppo-study tune --export`` (relative to the study
    file); its tuned values go on top of this entry's ``overrides`` (the search started from
    them, so a tuned value must not be silently replaced by the one it was tuned from)."""
    overrides: dict[StrictStr, Any] = Field(default_factory=dict)
    """Hyperparameters by config field name, applied on top of the algorithm's defaults."""
    env_overrides: dict[StrictStr, dict[StrictStr, Any]] = Field(default_factory=dict)
    """Per environment id: hyperparameters applied on top of ``overrides`` for that env only."""

    @field_validator("name")
    @classmethod
    def _registered(cls, name: str) -> str:
        get_algorithm(name)
        return name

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
        entry = get_algorithm(self.name)
        _check_overrides(entry, {}, self.overrides, ("overrides",))
        for env_id, extra in self.env_overrides.items():
            _check_overrides(entry, self.overrides, extra, ("env_overrides", env_id))
        return self

    def config(self, env_id: str) -> Any:
        """The resolved frozen config dataclass for ``env_id``: defaults < overrides < env's."""
        merged = {**self.overrides, **self.env_overrides.get(env_id, {})}
        return get_algorithm(self.name).make_config(merged)


def _check_overrides(
    entry: AlgorithmEntry, base: Mapping[str, Any], layer: Mapping[str, Any], where: Loc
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
        data, _ = _parse_yaml(_read(path, str(path)), str(path))
    except StudyFileError as err:
        raise FieldError(str(err), where) from None
    if not isinstance(data, Mapping) or not isinstance(data.get("overrides"), Mapping):
        raise FieldError(f"{path}: not an overrides file (algorithm:, overrides:)", where)
    if data.get("algorithm") != algorithm:
        raise FieldError(
            f"{path}: holds overrides for {data.get('algorithm')!r}, not {algorithm!r}", where
        )
    return dict(data["overrides"])


class EnvironmentSpec(Section):
    """One environment of the grid and the training budget on it."""

    id: StrictStr
    """A registered Gymnasium id with a Box action space, e.g. ``Walker2d-v5``."""
    steps: Count | None = None
    """Training budget in env steps, summed over the parallel envs (give this or ``episodes``)."""
    episodes: Count | None = None
    """Training budget in completed episodes, as the GPPO paper counts (10k on Walker2d)."""
    num_envs: Count | None = None
    """Parallel envs; default: the algorithm's own (8 for PPO and GPPO, 1 for DDPG)."""

    @field_validator("id")
    @classmethod
    def _registered(cls, env_id: str) -> str:
        check_env_id(env_id)
        return env_id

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
        if self.episodes is not None:
            return Budget(self.episodes, "episodes")
        assert self.steps is not None  # _one_budget guarantees one of the two
        return Budget(self.steps, "steps")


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


class EvaluationSpec(Section):
    """How trained models are evaluated."""

    episodes: Count = 100
    """Episodes of the final evaluation, on each evaluation perturbation."""
    every: Count | None = None
    """Env steps between periodic evaluations during training; ``null``: final only."""
    periodic_episodes: Count = 10
    """Episodes of each periodic evaluation, on each evaluation perturbation."""
    deterministic: StrictBool = True
    """Act with the policy's mean action (``true``) or sample from the policy."""


def _cpu_count() -> int:
    return os.cpu_count() or 1


class LocalExecutor(Section):
    """Each run in its own process on this machine, one torch thread each."""

    kind: Literal["local"] = "local"
    workers: Count = Field(default_factory=_cpu_count)
    """Runs at a time; default: the CPU count."""


class RayExecutor(Section):
    """Each run as a Ray task on an existing cluster (``ray start --head`` or a real one)."""

    kind: Literal["ray"]
    address: Annotated[StrictStr, Field(min_length=1)]
    """The cluster: ``auto``, ``ray://host:10001`` or ``host:6379``."""
    resources: dict[StrictStr, Annotated[float, Field(ge=0, allow_inf_nan=False)]] = Field(
        default_factory=dict
    )
    """Ray resources each run requests (``num_cpus``, ``num_gpus``, ``memory`` or custom
    names); empty: one CPU."""


ExecutorSpec = Annotated[LocalExecutor | RayExecutor, Field(discriminator="kind")]
#: Fields whose value is a discriminated union: pydantic puts the tag into error locations
#: (``executor.ray.address``, ``tuning.space.lr.float.low``); the loader drops it to match the
#: file. ``*`` stands for any key (a search-space parameter's name).
_UNION_FIELDS: tuple[Loc, ...] = (("executor",), ("tuning", "space", "*"))


class StudySpec(Section):
    """A whole study: the grid of seeds x algorithms x environments x training perturbations.

    Validating one makes each environment once (to check its action space and that every
    perturbation applies to it); nothing is started or written.
    """

    name: StrictStr
    """Identifier of the study: letters, digits, ``_ - .``; names its folder and experiment."""
    tracking: StrictStr | None = None
    """MLflow tracking URI; default: ``sqlite:///<output>/mlflow.db`` (nothing to start)."""
    output: Path
    """Folder for the study's files, relative to the working directory; default ``runs/<name>``."""
    seeds: tuple[Annotated[StrictInt, Field(ge=0)], ...]
    """A count N (seeds 0..N-1) or a list of distinct non-negative seeds."""
    algorithms: tuple[AlgorithmSpec, ...] = Field(min_length=1)
    """The algorithms compared, each at most once."""
    environments: tuple[EnvironmentSpec, ...] = Field(min_length=1)
    """The environments, each at most once, with their budgets."""
    perturbations: PerturbationsSpec = Field(default_factory=PerturbationsSpec)
    """Training variants (a grid axis) and evaluation variants; default: nominal only."""
    evaluation: EvaluationSpec = Field(default_factory=EvaluationSpec)
    """Final and periodic evaluation settings."""
    executor: ExecutorSpec = Field(default_factory=LocalExecutor)
    """Where the runs run: local processes (default) or a Ray cluster."""
    tuning: TuningSpec | None = None
    """A hyperparameter search run by ``gppo-study tune`` (:mod:`gppo.study.tuning_spec`)."""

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
        if not _NAME.fullmatch(name):
            raise ValueError(
                f"must be 1-100 letters, digits, '_', '-' or '.', starting with a letter or a "
                f"digit (it names a folder and an MLflow experiment), got {name!r}"
            )
        return name

    @field_validator("tracking")
    @classmethod
    def _store_uri(cls, uri: str | None) -> str | None:
        if uri is None or uri == "databricks":
            return uri
        scheme = uri.partition("://")[0].partition("+")[0] if "://" in uri else ""
        if scheme not in TRACKING_SCHEMES:
            raise ValueError(
                f"{uri!r} is not an MLflow URI this study can use: write sqlite:///path/mlflow.db "
                "or http://host:port (file stores such as ./mlruns are gone since MLflow 3.13)"
            )
        return uri

    @field_validator("seeds", mode="before")
    @classmethod
    def _seed_count(cls, seeds: Any) -> Any:
        if isinstance(seeds, list | tuple):
            return seeds
        if isinstance(seeds, bool) or not isinstance(seeds, int):
            raise ValueError(f"write a count (3) or a list of seeds ([0, 1, 2]), got {seeds!r}")
        if not 0 < seeds <= MAX_SEEDS:
            raise ValueError(
                f"a seed count must be between 1 and {MAX_SEEDS}, got {seeds} "
                "(or list the seeds: [0, 1, 2])"
            )
        return list(range(seeds))

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: tuple[int, ...]) -> tuple[int, ...]:
        if not seeds:
            raise ValueError("list at least one seed, or give a count")
        _check_distinct(list(seeds), lambda i: (i,))
        return seeds

    @field_validator("algorithms")
    @classmethod
    def _distinct_algorithms(
        cls, algorithms: tuple[AlgorithmSpec, ...]
    ) -> tuple[AlgorithmSpec, ...]:
        _check_distinct([a.name for a in algorithms], lambda i: (i, "name"))
        return algorithms

    @field_validator("environments")
    @classmethod
    def _distinct_envs(
        cls, environments: tuple[EnvironmentSpec, ...]
    ) -> tuple[EnvironmentSpec, ...]:
        _check_distinct([e.id for e in environments], lambda i: (i, "id"))
        return environments

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        env_ids = [env.id for env in self.environments]
        for i, algorithm in enumerate(self.algorithms):
            for env_id in algorithm.env_overrides:
                if env_id not in env_ids:
                    raise FieldError(
                        f"{env_id!r} is not one of the study's environments ({', '.join(env_ids)})",
                        ("algorithms", i, "env_overrides", env_id),
                    )
        for i, env_id in enumerate(env_ids):
            _check_env_takes(
                env_id,
                ("environments", i, "id"),
                [
                    (("perturbations", g, j), text)
                    for g in ("train", "evaluate")
                    for j, text in enumerate(getattr(self.perturbations, g))
                ],
            )
        if self.tuning is not None:
            tuning = self.tuning
            try:
                tuning.check_space(self.tuning_base())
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
        env when it lists that algorithm, else none (the defaults)."""
        if self.tuning is None:
            return {}
        for algorithm in self.algorithms:
            if algorithm.name == self.tuning.algorithm:
                return {**algorithm.overrides, **algorithm.env_overrides.get(self.tuning.env, {})}
        return {}

    @property
    def tracking_uri(self) -> str:
        """``tracking``, or an embedded sqlite store in the study's folder (absolute path)."""
        if self.tracking is not None:
            return self.tracking
        return f"sqlite:///{(self.output / 'mlflow.db').resolve().as_posix()}"


def _check_distinct(values: list[Any], path: Callable[[int], Loc]) -> None:
    """Raise at the first repeated value; ``path(i)`` is item ``i``'s location below the field."""
    for i, value in enumerate(values):
        if value in values[:i]:
            raise FieldError(f"{value!r} is listed twice", path(i))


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
            except UsageError as err:
                raise FieldError(str(err), loc) from None
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------
# The loader
# ---------------------------------------------------------------------------------------------


class _RefusedYamlError(Exception):
    """A refused YAML construct, with its 1-based line and its location in the data."""

    def __init__(self, line: int, loc: Loc, message: str) -> None:
        super().__init__(message)
        self.line, self.loc, self.message = line, loc, message


class _StudyLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also refuses explicit tags and duplicate keys.

    It tracks the location of the node being composed, so a refusal names its field. Composed
    nodes keep their start marks, which is where the error lines come from.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._loc: list[str | int] = []

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        # index: the key node for a mapping value, an int for a sequence item, None for a key.
        step = index.value if isinstance(index, yaml.ScalarNode) else index
        loc = tuple(self._loc) if step is None else (*self._loc, step)
        event = self.peek_event()  # type: ignore[no-untyped-call]  # untyped in types-PyYAML
        tag = getattr(event, "tag", None)  # alias events have none
        if tag is not None:
            shown = str(tag).replace("tag:yaml.org,2002:", "!!")
            raise _RefusedYamlError(
                event.start_mark.line + 1, loc, f"YAML tags are not allowed here (found {shown})"
            )
        if step is None:
            return super().compose_node(parent, index)
        self._loc.append(step)
        try:
            return super().compose_node(parent, index)
        finally:
            self._loc.pop()

    def compose_mapping_node(self, anchor: Any) -> yaml.MappingNode:
        node = super().compose_mapping_node(anchor)
        seen: set[str] = set()
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode):
                if key.value in seen:
                    loc = (*self._loc, key.value)
                    raise _RefusedYamlError(key.start_mark.line + 1, loc, "this key is given twice")
                seen.add(key.value)
        return node


# YAML 1.1 reads ``3e-4`` and ``1e5`` as strings (its floats need a dot); YAML 1.2 and every
# researcher read them as numbers. The class attribute is copied, so SafeLoader is unchanged.
_StudyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_study(path: str | Path) -> StudySpec:
    """Read, parse and validate a study file; nothing is started or written.

    Raises:
        StudyFileError: a missing or unreadable file, invalid YAML, a refused tag, or a value
            the schema or the engine rejects; the message is one line,
            ``<file>:<line>: <dotted.field.path>: <what is wrong>``.
    """
    file = str(path)
    data, root = _parse_yaml(_read(Path(path), file), file)
    if not isinstance(data, dict):
        raise StudyFileError(
            file,
            1 if root is None else root.start_mark.line + 1,
            None,
            f"a study file is a mapping (name:, seeds:, algorithms:, ...), not {_kind(data)}",
        )
    assert root is not None  # a mapping came from a node
    try:
        return StudySpec.model_validate(data, context={"base": Path(path).parent})
    except ValidationError as err:
        raise _file_error(file, root, err) from None


def _read(path: Path, file: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyFileError(file, None, None, "no such study file") from None
    except UnicodeDecodeError:
        raise StudyFileError(file, None, None, "not a UTF-8 text file") from None
    except OSError as err:
        raise StudyFileError(file, None, None, f"cannot read it: {err.strerror}") from None


def _parse_yaml(text: str, file: str) -> tuple[Any, yaml.Node | None]:
    """The file's data (plain dicts, lists and scalars) and its root node (for line numbers)."""
    loader = _StudyLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None, None
        if _expanded_size(root, {}, set()) > MAX_VALUES:
            raise StudyFileError(
                file,
                None,
                None,
                f"the file expands to more than {MAX_VALUES} values "
                "(YAML aliases used too often or recursively)",
            )
        return loader.construct_document(root), root
    except _RefusedYamlError as problem:
        raise StudyFileError(file, problem.line, _dotted(problem.loc), problem.message) from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line = None if mark is None else mark.line + 1
        context = f" ({err.context})" if err.context else ""
        raise StudyFileError(file, line, None, f"invalid YAML: {err.problem}{context}") from None
    except yaml.YAMLError as err:
        raise StudyFileError(file, None, None, f"invalid YAML: {err}") from None
    finally:
        loader.dispose()


def _expanded_size(node: yaml.Node, sizes: dict[int, int], active: set[int]) -> int:
    """Values under ``node`` with every alias expanded; cycles count as too many."""
    if id(node) in active:
        return MAX_VALUES + 1
    if id(node) not in sizes:
        active.add(id(node))
        if isinstance(node, yaml.MappingNode):
            children = [child for pair in node.value for child in pair]
        else:
            children = node.value if isinstance(node, yaml.SequenceNode) else []
        sizes[id(node)] = 1 + sum(_expanded_size(child, sizes, active) for child in children)
        active.discard(id(node))
    return sizes[id(node)]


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
    located = [(_line_of(root, loc), _dotted(loc), problem) for loc, problem in described]
    problems = tuple(_one_line(file, *item) for item in located)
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
    return loc, f"{message}, got {_shown(error['input'])}"


def _without_union_tags(loc: Loc) -> Loc:
    def union_above(i: int) -> bool:
        return any(
            len(field) == i and all(f in ("*", step) for f, step in zip(field, loc, strict=False))
            for field in _UNION_FIELDS
        )

    return tuple(step for i, step in enumerate(loc) if not (i and union_above(i)))


def _line_of(root: yaml.Node, loc: Loc) -> int:
    """1-based line of the deepest key or item of ``loc`` that the file has."""
    node, line = root, root.start_mark.line + 1
    for step in loc:
        if isinstance(node, yaml.MappingNode):
            pairs = [(k, v) for k, v in node.value if getattr(k, "value", None) == str(step)]
            if not pairs:
                break
            key, node = pairs[-1]
            line = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode) and isinstance(step, int):
            if not 0 <= step < len(node.value):
                break
            node = node.value[step]
            line = node.start_mark.line + 1
        else:
            break
    return line


def _dotted(loc: Loc) -> str | None:
    return ".".join(str(step) for step in loc) or None


def _kind(value: Any) -> str:
    if value is None:
        return "empty"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list"
    return f"a {type(value).__name__} ({value!r})"


def _shown(value: Any) -> str:
    if isinstance(value, Mapping | list | tuple):
        return _kind(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
