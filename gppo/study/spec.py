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

import itertools
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import gymnasium as gym
import yaml
from pydantic import (
    Field,
    PrivateAttr,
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
from gppo.algorithms.catalogue import ConfigEntry, config_entry
from gppo.algorithms.presets import preset_envs, preset_overrides
from gppo.arithmetic import Mode
from gppo.choices import ActionMode
from gppo.envs.make import check_env_id, make_env
from gppo.envs.perturbations import SCALE_AXES, apply_perturbation, parse_perturbation, scaled
from gppo.envs.simulation import check_simulates
from gppo.errors import UsageError
from gppo.seeds import MAX_SEED
from gppo.study.sections import (
    Count,
    FieldError,
    Loc,
    Section,
    canonical_perturbations,
    check_distinct,
    distinct_seeds,
    optional_distinct,
    seed_list,
)
from gppo.study.stores import check_syntax, in_memory_sqlite
from gppo.study.study_file import (
    StudyFileError,
    dotted,
    line_of,
    one_line,
    parse_yaml,
    read_study,
    read_text,
    shown,
)
from gppo.study.tuning_spec import TuningSpec
from gppo.uris import redact

#: At most this many seeds: a count is expanded into a list when the file is loaded.
MAX_SEEDS = 1000
#: Executor kinds, the discriminator values of :data:`ExecutorSpec`.
EXECUTOR_KINDS = ("local", "ray")
#: MLflow store schemes a study may name. File stores (``./mlruns``, ``file:``) raise since
#: MLflow 3.13 (docs/design.md), so they are refused here rather than when the runner starts.
TRACKING_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql", "http", "https", "databricks")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


# ---------------------------------------------------------------------------------------------
# The schema
# ---------------------------------------------------------------------------------------------


class AlgorithmSpec(Section):
    """One algorithm of the grid with its hyperparameters."""

    name: StrictStr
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

    @field_validator("name")
    @classmethod
    def _registered(cls, name: str) -> str:
        config_entry(name)
        return name

    @field_validator("label")
    @classmethod
    def _safe_label(cls, label: str | None) -> str | None:
        return None if label is None else _identifier(label, 60, "runs and table rows")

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
        return canonical_perturbations(texts)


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


#: A scale of a dynamics parameter: a finite positive number (``0.5``, ``2``).
Scale = Annotated[float, Field(gt=0, allow_inf_nan=False, strict=True)]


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
    MLflow (``system/*`` metrics, :mod:`gppo.study.system_metrics`); ``false``: none. Not part
    of a run's config hash."""
    executor: ExecutorSpec = Field(default_factory=LocalExecutor)
    """Where the runs run: local processes (default) or a Ray cluster."""
    arithmetic: Mode = "native"
    """The kernels every run computes with (:mod:`gppo.arithmetic`): ``native``, this CPU's
    fastest (the same digits on the same CPU kind), or ``portable``, kernels every x86-64 CPU
    with AVX2 and FMA runs alike, on one thread. Not part of a run's config hash: a study keeps
    the mode its runs were computed in (the runner refuses to add runs of the other mode)."""
    tuning: TuningSpec | None = None
    """A hyperparameter search run by ``gppo-study tune`` (:mod:`gppo.study.tuning_spec`)."""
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
        return _identifier(name, 100, "a folder and an MLflow experiment")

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

    @field_validator("seeds", mode="before")
    @classmethod
    def _seed_count(cls, seeds: Any) -> Any:
        return seed_list(seeds, MAX_SEEDS)

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, seeds: tuple[int, ...]) -> tuple[int, ...]:
        return distinct_seeds(seeds)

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


def _identifier(value: str, limit: int, names: str) -> str:
    """``value`` if it is 1 to ``limit`` letters, digits, ``_ - .`` starting with a letter or a
    digit (it names ``names``: files, runs, rows); else a ValueError saying so."""
    if _NAME.fullmatch(value) and len(value) <= limit:
        return value
    raise ValueError(
        f"must be 1-{limit} letters, digits, '_', '-' or '.', starting with a letter or a "
        f"digit (it names {names}), got {value!r}"
    )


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
    :func:`~gppo.study.study_file.read_study` read (``root`` gives each error its line).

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
