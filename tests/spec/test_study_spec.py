"""Study files: the schema, the loader's one-line errors, the grid and its content hashes."""

from __future__ import annotations

import io
import os
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError
from rich.console import Console

from gppo.algorithms import get_algorithm
from gppo.algorithms.budget import Budget
from gppo.algorithms.catalogue import hashed_config
from gppo.envs import parse_perturbation
from gppo.errors import UsageError
from gppo.spec import (
    EvaluationSpec,
    LocalExecutor,
    Plan,
    RayExecutor,
    RunSpec,
    StudyFileError,
    StudySpec,
    canonical_json,
    expand,
    load_study,
    plan_table,
)

STUDIES = Path(__file__).resolve().parents[2] / "studies"

#: A study using every section; the error cases below edit one line of it.
VALID = """\
name: demo
tracking: sqlite:///somewhere/mlflow.db
output: out/demo
seeds: 2
algorithms:
  - name: ppo
    overrides:
      hidden: [32, 32]
      policy_lr: 0.001
    env_overrides:
      Pendulum-v1:
        gamma: 0.95
  - name: ddpg
environments:
  - id: Pendulum-v1
    steps: 2000
  - id: InvertedPendulum-v5
    episodes: 50
    num_envs: 2
perturbations:
  train: [nominal, gravity=0.5]
  evaluate: [nominal, "gravity=1.50", gravity=moon]
evaluation:
  episodes: 5
  every: 1000
  periodic_episodes: 2
  deterministic: false
executor:
  kind: ray
  address: auto
  resources: {num_cpus: 1}
"""

MINIMAL = """\
name: mini
seeds: 1
algorithms: [{name: ppo}]
environments: [{id: Pendulum-v1, steps: 1000}]
"""


def write(tmp_path: Path, text: str, name: str = "study.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def edit(text: str, old: str, new: str) -> str:
    """``text`` with its one occurrence of ``old`` replaced (the test fails if there is none)."""
    assert text.count(old) == 1, f"{old!r} must occur once"
    return text.replace(old, new)


def line_of(text: str, needle: str) -> int:
    """1-based line of the one line that contains ``needle``."""
    lines = [i for i, line in enumerate(text.splitlines(), 1) if needle in line]
    assert len(lines) == 1, f"{needle!r} must be on exactly one line"
    return lines[0]


def load_error(tmp_path: Path, text: str) -> tuple[Path, StudyFileError]:
    path = write(tmp_path, text)
    with pytest.raises(StudyFileError) as info:
        load_study(path)
    assert "\n" not in str(info.value)
    return path, info.value


# ---------------------------------------------------------------------------------------------
# Loading valid studies
# ---------------------------------------------------------------------------------------------


def test_full_study_loads(tmp_path: Path) -> None:
    spec = load_study(write(tmp_path, VALID))
    assert spec.name == "demo"
    assert spec.tracking_uri == "sqlite:///somewhere/mlflow.db"
    assert spec.output == Path("out/demo")
    assert spec.seeds == (0, 1)
    ppo, ddpg = spec.algorithms
    assert (ppo.name, ddpg.name) == ("ppo", "ddpg")
    assert ppo.overrides == {"hidden": [32, 32], "policy_lr": 0.001}
    assert ppo.config("Pendulum-v1").gamma == 0.95
    assert ppo.config("InvertedPendulum-v5").gamma == 0.99
    assert ppo.config("InvertedPendulum-v5").hidden == (32, 32)
    pendulum, inverted = spec.environments
    assert pendulum.budget == Budget(2000, "steps")
    assert inverted.budget == Budget(50, "episodes")
    assert (pendulum.num_envs, inverted.num_envs) == (None, 2)
    # Perturbations are stored in their canonical form.
    assert spec.perturbations.train == ("nominal", "gravity=0.5")
    assert spec.perturbations.evaluate == ("nominal", "gravity=1.5", "gravity=moon")
    assert spec.evaluation == EvaluationSpec(
        episodes=5, every=1000, periodic_episodes=2, deterministic=False
    )
    assert spec.executor == RayExecutor(kind="ray", address="auto", resources={"num_cpus": 1.0})


def test_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    spec = load_study(write(tmp_path, MINIMAL))
    assert spec.tracking is None
    assert spec.output == Path("runs/mini")
    assert spec.tracking_uri == f"sqlite:///{(tmp_path / 'runs/mini/mlflow.db').resolve()}"
    assert spec.perturbations.train == spec.perturbations.evaluate == ("nominal",)
    assert spec.evaluation == EvaluationSpec(
        episodes=100, every=None, periodic_episodes=10, deterministic=True
    )
    assert spec.executor == LocalExecutor(kind="local", workers=os.cpu_count() or 1)


def test_seed_list_keeps_its_order(tmp_path: Path) -> None:
    spec = load_study(write(tmp_path, edit(MINIMAL, "seeds: 1", "seeds: [5, 0, 42]")))
    assert spec.seeds == (5, 0, 42)


def test_yaml_conveniences(tmp_path: Path) -> None:
    """Exponent floats are numbers (YAML 1.1 reads 3e-4 as text); anchors, aliases and merge
    keys work; an integral float is a count."""
    text = """\
name: conveniences
seeds: 1
algorithms:
  - name: ppo
    overrides: &small {hidden: [16, 16], policy_lr: 3e-4}
  - name: ddpg
    overrides: {<<: *small, batch_size: 32}
environments: [{id: Pendulum-v1, steps: 1e5}]
"""
    spec = load_study(write(tmp_path, text))
    ppo, ddpg = spec.algorithms
    assert ppo.overrides == {"hidden": [16, 16], "policy_lr": 3e-4}
    assert ddpg.overrides == {"hidden": [16, 16], "policy_lr": 3e-4, "batch_size": 32}
    assert spec.environments[0].steps == 100_000


def test_alias_bombs_are_refused(tmp_path: Path) -> None:
    levels = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    levels += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 7)]
    _, err = load_error(tmp_path, "\n".join(levels) + "\n")
    assert "expands to more than 100000 values" in str(err)
    _, err = load_error(tmp_path, "name: &loop [*loop]\n")
    assert "expands to more than" in str(err)


def test_loading_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = write(tmp_path, MINIMAL)
    load_study(path)
    assert list(tmp_path.iterdir()) == [path]


MINI_ENV = {"id": "Pendulum-v1", "steps": 100}


def test_spec_validates_without_a_file() -> None:
    """The models stand alone (a tuner builds specs in code); they are frozen."""
    spec = StudySpec.model_validate(
        {"name": "x", "seeds": 2, "algorithms": [{"name": "ddpg"}], "environments": [MINI_ENV]}
    )
    assert spec.seeds == (0, 1)
    with pytest.raises(ValidationError):
        spec.name = "y"
    with pytest.raises(ValidationError, match="no hyperparameter 'lrr'"):
        StudySpec.model_validate(
            {
                "name": "x",
                "seeds": 1,
                "algorithms": [{"name": "ppo", "overrides": {"lrr": 1}}],
                "environments": [MINI_ENV],
            }
        )


# ---------------------------------------------------------------------------------------------
# Errors: one line, <file>:<line>: <field.path>: <what is wrong>
# ---------------------------------------------------------------------------------------------

#: (old text of VALID, new text, field path, a unique text on the line at fault, message part)
CASES = [
    pytest.param(
        "seeds: 2", "seeds: 2\nsedes: 3", "sedes", "sedes:", "did you mean 'seeds'", id="top-key"
    ),
    pytest.param(
        "  every: 1000",
        "  evry: 1000",
        "evaluation.evry",
        "evry:",
        "unknown key 'evry' (did you mean 'every'?)",
        id="nested-key",
    ),
    pytest.param(
        "  - name: ddpg",
        "  - name: ddpg\n    overides: {}",
        "algorithms.1.overides",
        "overides:",
        "did you mean 'overrides'",
        id="list-item-key",
    ),
    pytest.param(
        "seeds: 2", "seeds: 0", "seeds", "seeds:", "seed count must be between 1", id="seeds-0"
    ),
    pytest.param(
        "seeds: 2",
        "seeds:\n  - 0\n  - 3\n  - 3  # again",
        "seeds.2",
        "# again",
        "3 is listed twice",
        id="seeds-duplicate",
    ),
    pytest.param(
        "seeds: 2",
        "seeds:\n  - 0\n  - -1  # negative",
        "seeds.1",
        "# negative",
        "must be greater than or equal to 0, got -1",
        id="seeds-negative",
    ),
    pytest.param(
        "seeds: 2", "seeds: two", "seeds", "seeds:", "a count (3) or a list", id="seeds-type"
    ),
    pytest.param(
        "  - name: ddpg",
        "  - name: dqn",
        "algorithms.1.name",
        "name: dqn",
        "unknown algorithm 'dqn' (known: ddpg, gppo, ppo)",
        id="algorithm",
    ),
    pytest.param(
        "  - name: ddpg",
        "  - name: ppo  # again",
        "algorithms.1.name",
        "# again",
        "'ppo' is listed twice",
        id="algorithm-duplicate",
    ),
    pytest.param(
        "      policy_lr: 0.001",
        "      polcy_lr: 0.001",
        "algorithms.0.overrides.polcy_lr",
        "polcy_lr",
        "ppo has no hyperparameter 'polcy_lr'; did you mean policy_lr",
        id="hyperparameter",
    ),
    pytest.param(
        "        gamma: 0.95",
        "        gama: 0.95",
        "algorithms.0.env_overrides.Pendulum-v1.gama",
        "gama:",
        "ppo has no hyperparameter 'gama'",
        id="env-hyperparameter",
    ),
    pytest.param(
        "      hidden: [32, 32]",
        "      hidden: big",
        "algorithms.0.overrides.hidden",
        "hidden:",
        "ppo.hidden must be a list, got 'big'",
        id="hyperparameter-type",
    ),
    pytest.param(
        "        gamma: 0.95",
        "        gamma: 1.5",
        "algorithms.0.env_overrides.Pendulum-v1.gamma",
        "gamma:",
        "gamma must be in (0, 1]",
        id="hyperparameter-range",
    ),
    pytest.param(
        "  - name: ddpg",
        "  - name: gppo\n    overrides: {policy_hidden: []}",
        "algorithms.1.overrides.policy_hidden",
        "policy_hidden: []",
        "gppo: policy_hidden needs at least one hidden layer",
        id="gppo-no-hidden-layer",
    ),
    pytest.param(
        "  - name: ddpg",
        "  - name: gppo\n    overrides: {value_hidden: []}",
        "algorithms.1.overrides.value_hidden",
        "value_hidden: []",
        "gppo: value_hidden needs at least one hidden layer",
        id="gppo-no-value-hidden-layer",
    ),
    pytest.param(
        "      Pendulum-v1:",
        "      Hopper-v5:",
        "algorithms.0.env_overrides.Hopper-v5",
        "Hopper-v5:",
        "'Hopper-v5' is not one of the study's environments",
        id="env-overrides-env",
    ),
    pytest.param(
        "name: demo", "name: [demo]", "name", "[demo]", "valid string, got a list", id="name-type"
    ),
    pytest.param(
        "name: demo", "name: my study", "name", "my study", "letters, digits", id="name-unsafe"
    ),
    pytest.param(
        '  evaluate: [nominal, "gravity=1.50", gravity=moon]',
        "  evaluate: nominal",
        "perturbations.evaluate",
        "evaluate:",
        "must be a list, got 'nominal'",
        id="list-type",
    ),
    pytest.param(
        "  episodes: 5\n",
        "  episodes: many\n",
        "evaluation.episodes",
        "episodes: many",
        "must be a valid integer, got 'many'",
        id="int-type",
    ),
    pytest.param(
        "  deterministic: false",
        "  deterministic: 1",
        "evaluation.deterministic",
        "deterministic:",
        "valid boolean, got 1",
        id="bool-type",
    ),
    pytest.param(
        "  deterministic: false",
        "  deterministic: false\n  modes: [mean, authors]",
        "evaluation.deterministic",
        "deterministic:",
        "give the action modes in modes, or deterministic, not both",
        id="modes-and-deterministic",
    ),
    pytest.param(
        "  deterministic: false",
        "  modes: [mean, authors, mean]",
        "evaluation.modes.2",
        "modes:",
        "'mean' is listed twice",
        id="mode-twice",
    ),
    pytest.param(
        "  deterministic: false",
        "  modes: [mean, greedy]",
        "evaluation.modes.1",
        "modes:",
        "'mean', 'sampled' or 'authors'",
        id="unknown-mode",
    ),
    pytest.param(
        "  deterministic: false",
        "  modes: []",
        "evaluation.modes",
        "modes:",
        "list at least one action mode",
        id="no-mode",
    ),
    pytest.param(
        "seeds: 2\n",
        "seeds: 2\nsystem_metrics: sometimes\n",
        "system_metrics",
        "system_metrics: sometimes",
        "valid boolean, got 'sometimes'",
        id="system-metrics-type",
    ),
    pytest.param(
        "  - id: InvertedPendulum-v5",
        "  - id: InvertedPendulum-v9",
        "environments.1.id",
        "InvertedPendulum-v9",
        "unknown environment 'InvertedPendulum-v9'; did you mean InvertedPendulum-v5",
        id="env-id",
    ),
    pytest.param(
        "  - id: InvertedPendulum-v5",
        "  - id: Pendulum-v1  # again",
        "environments.1.id",
        "# again",
        "'Pendulum-v1' is listed twice",
        id="env-duplicate",
    ),
    pytest.param(
        "  - id: InvertedPendulum-v5",
        "  - id: CartPole-v1",
        "environments.1.id",
        "CartPole-v1",
        "Discrete action space",
        id="env-discrete",
    ),
    pytest.param(
        "    steps: 2000",
        "    steps: 2000\n    episodes: 10  # both",
        "environments.0.episodes",
        "# both",
        "steps or in episodes, not both",
        id="budget-both",
    ),
    pytest.param(
        "    steps: 2000\n",
        "",
        "environments.0",
        "id: Pendulum-v1",
        "a training budget is required",
        id="budget-neither",
    ),
    pytest.param(
        "    steps: 2000",
        "    steps: 0",
        "environments.0.steps",
        "steps: 0",
        "must be greater than 0, got 0",
        id="budget-zero",
    ),
    pytest.param(
        "    episodes: 50",
        "    episodes: -5",
        "environments.1.episodes",
        "episodes: -5",
        "must be greater than 0, got -5",
        id="budget-negative",
    ),
    pytest.param(
        "    num_envs: 2",
        "    num_envs: 0",
        "environments.1.num_envs",
        "num_envs",
        "greater than 0",
        id="num-envs",
    ),
    pytest.param(
        '  evaluate: [nominal, "gravity=1.50", gravity=moon]',
        '  evaluate: [nominal, "gravity=1.50", gravity=-1]',
        "perturbations.evaluate.2",
        "evaluate:",
        "the scale must be a positive number, got -1",
        id="perturbation-scale",
    ),
    pytest.param(
        "  train: [nominal, gravity=0.5]",
        "  train:\n    - nominal\n    - wind=3  # here",
        "perturbations.train.1",
        "# here",
        "unknown kind 'wind'",
        id="perturbation-kind",
    ),
    pytest.param(
        "gravity=moon]",
        "gravity=1.5]",
        "perturbations.evaluate.2",
        "evaluate:",
        "'gravity=1.5' is listed twice (as 'gravity=1.5')",
        id="perturbation-duplicate",
    ),
    pytest.param(
        "  train: [nominal, gravity=0.5]",
        "  train: [nominal, mass=1.2]",
        "perturbations.train.1",
        "train:",
        "Pendulum-v1 is not a MuJoCo env: it cannot take mass=1.2",
        id="perturbation-unfit",
    ),
    pytest.param(
        "  train: [nominal, gravity=0.5]",
        "  train: []",
        "perturbations.train",
        "train:",
        "at least one perturbation",
        id="perturbation-empty",
    ),
    pytest.param(
        "  address: auto\n",
        "",
        "executor.address",
        "executor:",
        "is required",
        id="ray-address",
    ),
    pytest.param(
        "  kind: ray",
        "  kind: slurm",
        "executor.kind",
        "kind: slurm",
        "must be one of 'local', 'ray', got 'slurm'",
        id="executor-kind",
    ),
    pytest.param(
        "  kind: ray\n  address: auto\n  resources: {num_cpus: 1}",
        "  workers: 2",
        "executor.kind",
        "executor:",
        "is required (one of 'local', 'ray')",
        id="executor-no-kind",
    ),
    pytest.param(
        "  kind: ray",
        "  kind: local",
        "executor.address",
        "address: auto",
        "unknown key 'address'",
        id="local-executor-key",
    ),
    pytest.param(
        "  resources: {num_cpus: 1}",
        "  resources: {num_cpus: -1}",
        "executor.resources.num_cpus",
        "resources:",
        "greater than or equal to 0",
        id="ray-resources",
    ),
    pytest.param(
        "tracking: sqlite:///somewhere/mlflow.db",
        "tracking: ./mlruns",
        "tracking",
        "tracking:",
        "not an MLflow URI",
        id="tracking-file-store",
    ),
    pytest.param(
        "seeds: 2", "seeds: 2\nseeds: 3  # twice", "seeds", "# twice", "given twice", id="yaml-dup"
    ),
    pytest.param("name: demo\n", "", "name", "tracking:", "is required", id="missing-name"),
    pytest.param(
        "seeds: 2",
        "seeds: 2\narithmetic: fast",
        "arithmetic",
        "arithmetic:",
        "'native' or 'portable'",
        id="arithmetic",
    ),
]


@pytest.mark.parametrize(("old", "new", "field", "needle", "part"), CASES)
def test_error_names_file_line_and_field(
    tmp_path: Path, old: str, new: str, field: str, needle: str, part: str
) -> None:
    text = edit(VALID, old, new)
    path, err = load_error(tmp_path, text)
    line = line_of(text, needle)
    assert str(err).startswith(f"{path}:{line}: {field}: "), str(err)
    assert part in str(err)
    assert (err.file, err.line, err.field) == (str(path), line, field)


def test_every_problem_is_kept(tmp_path: Path) -> None:
    text = edit(edit(VALID, "seeds: 2", "seeds: 0"), "  episodes: 5\n", "  episodes: 0\n")
    _, err = load_error(tmp_path, text)
    assert len(err.problems) == 2
    assert err.problems[0] == str(err)
    assert err.problems[1].endswith(": evaluation.episodes: must be greater than 0, got 0")


def test_no_echo_of_a_deeper_error(tmp_path: Path) -> None:
    """A list whose only item fails is not also reported as too short."""
    text = edit(MINIMAL, "[{name: ppo}]", "[{name: ppo, overrides: {clip_eps: 0}}]")
    _, err = load_error(tmp_path, text)
    assert err.problems == (str(err),)
    assert err.field == "algorithms.0.overrides.clip_eps"


@pytest.mark.parametrize(
    ("text", "line", "part"),
    [
        pytest.param("name: demo\n  seeds: 3\n", 2, "mapping values are not allowed", id="indent"),
        pytest.param("name: demo\nseeds: [1, 2\n", 3, "expected ',' or ']'", id="unclosed"),
        pytest.param("name: a\n---\nname: b\n", 2, "expected a single document", id="two-docs"),
        pytest.param("name: *nowhere\n", 1, "undefined alias", id="alias"),
    ],
)
def test_yaml_syntax_error(tmp_path: Path, text: str, line: int, part: str) -> None:
    path, err = load_error(tmp_path, text)
    assert str(err).startswith(f"{path}:{line}: invalid YAML: "), str(err)
    assert part in str(err)


@pytest.mark.parametrize(
    ("value", "field", "shown"),
    [
        ("name: !!python/object/apply:os.system ['touch {dir}/pwned']", "name", "!!python/object"),
        ("name: !!python/name:os.system", "name", "!!python/name:os.system"),
        ("seeds: !!python/tuple [0, 1]", "seeds", "!!python/tuple"),
        ("name: !custom demo", "name", "!custom"),
        ("name: ! demo", "name", "!"),
        ("name: !!str demo", "name", "!!str"),
        ("algorithms:\n  - !!map {name: ppo}", "algorithms.0", "!!map"),
        (
            "algorithms: [{name: ppo, overrides: {lr: !!float 1}}]",
            "algorithms.0.overrides.lr",
            "!!float",
        ),
    ],
)
def test_yaml_tags_are_refused(tmp_path: Path, value: str, field: str, shown: str) -> None:
    """No tag is constructed, not even a harmless one: a study file is plain data."""
    key = value.partition(":")[0]
    lines = [line for line in MINIMAL.splitlines() if not line.startswith(key + ":")]
    text = "\n".join([*lines, value.replace("{dir}", str(tmp_path))]) + "\n"
    path, err = load_error(tmp_path, text)
    line = len(text.splitlines())  # the tag is on the last line
    assert str(err).startswith(f"{path}:{line}: {field}: YAML tags are not allowed"), str(err)
    assert f"(found {shown}" in str(err)
    assert not (tmp_path / "pwned").exists()


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    with pytest.raises(StudyFileError) as info:
        load_study(path)
    assert str(info.value) == f"{path}: no such study file"


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(StudyFileError, match=r"not a regular file \(a folder\)"):
        load_study(tmp_path)
    (tmp_path / "bin.yaml").write_bytes(b"name: \xff\xfe\n")
    with pytest.raises(StudyFileError, match="not a UTF-8 text file"):
        load_study(tmp_path / "bin.yaml")


@pytest.mark.parametrize(
    ("text", "line", "kind"),
    [("- name: a\n- name: b\n", 1, "a list"), ("", 1, "empty"), ("\n\n'just text'\n", 3, "a str")],
)
def test_top_level_must_be_a_mapping(tmp_path: Path, text: str, line: int, kind: str) -> None:
    path, err = load_error(tmp_path, text)
    assert str(err).startswith(f"{path}:{line}: a study file is a mapping"), str(err)
    assert f"not {kind}" in str(err)


def test_study_file_error_is_a_usage_error(tmp_path: Path) -> None:
    """The CLI prints UsageErrors without a traceback and exits with code 2; the error survives
    a trip between processes."""
    _, err = load_error(tmp_path, edit(VALID, "seeds: 2", "seeds: 0"))
    assert isinstance(err, UsageError)
    copy = pickle.loads(pickle.dumps(err))
    assert (str(copy), copy.line, copy.field, copy.problems) == (
        str(err),
        err.line,
        err.field,
        err.problems,
    )


# ---------------------------------------------------------------------------------------------
# Expansion
# ---------------------------------------------------------------------------------------------


def plan_of(tmp_path: Path, text: str, name: str = "study.yaml") -> Plan:
    return expand(load_study(write(tmp_path, text, name)))


def test_expansion_count_and_order(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, VALID)
    assert plan.name == "demo"
    assert len(plan.runs) == 2 * 2 * 2 * 2  # seeds x algorithms x environments x train
    assert [run.name for run in plan.runs[:8]] == [
        "ppo/Pendulum-v1/nominal/seed=0",
        "ppo/Pendulum-v1/gravity=0.5/seed=0",
        "ppo/InvertedPendulum-v5/nominal/seed=0",
        "ppo/InvertedPendulum-v5/gravity=0.5/seed=0",
        "ddpg/Pendulum-v1/nominal/seed=0",
        "ddpg/Pendulum-v1/gravity=0.5/seed=0",
        "ddpg/InvertedPendulum-v5/nominal/seed=0",
        "ddpg/InvertedPendulum-v5/gravity=0.5/seed=0",
    ]
    assert [run.seed for run in plan.runs] == [0] * 8 + [1] * 8
    assert [run.name for run in plan.runs[8:]] == [
        run.name.replace("seed=0", "seed=1") for run in plan.runs[:8]
    ]


def test_runs_are_fully_resolved(tmp_path: Path) -> None:
    runs = {run.name: run for run in plan_of(tmp_path, VALID).runs}
    ppo = runs["ppo/Pendulum-v1/gravity=0.5/seed=1"]
    assert ppo.algorithm == "ppo"
    assert ppo.config.gamma == 0.95  # env override
    assert ppo.config.hidden == (32, 32)  # overrides, as the config dataclass holds it
    assert ppo.config.policy_lr == 0.001
    assert ppo.num_envs == get_algorithm("ppo").default_num_envs
    assert ppo.perturbation == "gravity=0.5"
    assert ppo.eval_perturbations == ("nominal", "gravity=1.5", "gravity=moon")
    assert ppo.evaluation.episodes == 5
    assert ppo.budget == Budget(2000, "steps")
    assert (ppo.budget_amount, ppo.budget_unit) == (2000, "steps")
    assert runs["ppo/InvertedPendulum-v5/nominal/seed=0"].config.gamma == 0.99
    ddpg = runs["ddpg/InvertedPendulum-v5/nominal/seed=0"]
    assert ddpg.config == get_algorithm("ddpg").make_config()
    assert ddpg.num_envs == 2
    assert ddpg.budget == Budget(50, "episodes")
    assert runs["ddpg/Pendulum-v1/nominal/seed=0"].num_envs == 1
    env = ppo.env_spec()
    assert (env.env_id, env.perturbation, env.num_envs) == (
        "Pendulum-v1",
        parse_perturbation("gravity=0.5"),
        8,
    )
    assert ppo.env_spec("gravity=moon").perturbation == parse_perturbation("gravity=moon")


def test_run_name_format(tmp_path: Path) -> None:
    text = edit(MINIMAL, "seeds: 1", "seeds: [2]")
    text = edit(text, "algorithms: [{name: ppo}]", "algorithms: [{name: gppo}]")
    text = edit(text, "{id: Pendulum-v1, steps: 1000}", "{id: Walker2d-v5, steps: 1000}")
    text += "perturbations: {train: [gravity=0.50]}\n"
    (run,) = plan_of(tmp_path, text).runs
    assert run.name == "gppo/Walker2d-v5/gravity=0.5/seed=2"


def test_to_dict_is_plain_json_data(tmp_path: Path) -> None:
    run = plan_of(tmp_path, VALID).runs[0]
    data = run.to_dict()
    assert set(data) == {
        "hash_version",
        "algorithm",
        "config",
        "env",
        "evaluation",
        "seed",
        "budget",
    }
    assert data["env"] == {"id": "Pendulum-v1", "num_envs": 8, "perturbation": "nominal"}
    assert data["evaluation"]["perturbations"] == ["nominal", "gravity=1.5", "gravity=moon"]
    assert data["budget"] == {"amount": 2000, "unit": "steps"}
    canonical_json(data)  # raises on anything but JSON types


# ---------------------------------------------------------------------------------------------
# Content hashes
# ---------------------------------------------------------------------------------------------


def hashes(tmp_path: Path, text: str) -> dict[str, str]:
    return {run.name: run.config_hash for run in plan_of(tmp_path, text).runs}


def changed(before: dict[str, str], after: dict[str, str]) -> set[str]:
    assert before.keys() == after.keys()
    return {name for name in before if before[name] != after[name]}


def test_same_study_same_hashes(tmp_path: Path) -> None:
    first = hashes(tmp_path, VALID)
    assert first == hashes(tmp_path, VALID)
    assert len(set(first.values())) == len(first)
    assert all(len(h) == 16 and int(h, 16) >= 0 for h in first.values())


def test_hash_is_machine_independent() -> None:
    """A hand-built run has a pinned hash: canonical JSON does not depend on the platform, the
    insertion order of keys, or how a float was written."""
    config = get_algorithm("ppo").make_config(
        {"policy_lr": 0.1 + 0.2, "hidden": [64, 64], "target_kl": None}
    )
    evaluation = EvaluationSpec(episodes=10, every=None, periodic_episodes=10, deterministic=True)
    run = RunSpec("ppo", config, "Walker2d-v5", 8, "gravity=0.5", ("nominal",), evaluation, 3,
                  1000, "steps")  # fmt: skip
    assert run.config_hash == "27950f05921334e5"
    fields = run.to_dict()
    assert canonical_json(dict(reversed(list(fields.items())))) == canonical_json(fields)


def test_ints_and_floats_written_alike_hash_alike(tmp_path: Path) -> None:
    as_float = edit(VALID, "      policy_lr: 0.001", "      policy_lr: 1.0")
    as_int = edit(VALID, "      policy_lr: 0.001", "      policy_lr: 1")
    assert hashes(tmp_path, as_float) == hashes(tmp_path, as_int)


@pytest.mark.parametrize(
    ("old", "new", "affected"),
    [
        pytest.param("      policy_lr: 0.001", "      policy_lr: 0.002", "ppo/", id="overrides"),
        pytest.param(
            "        gamma: 0.95", "        gamma: 0.9", "ppo/Pendulum-v1/", id="env-overrides"
        ),
        pytest.param("    steps: 2000", "    steps: 3000", "/Pendulum-v1/", id="budget"),
        pytest.param("    num_envs: 2", "    num_envs: 4", "/InvertedPendulum-v5/", id="num-envs"),
        pytest.param("  episodes: 5\n", "  episodes: 6\n", "/", id="eval-episodes"),
        pytest.param("  every: 1000", "  every: null", "/", id="eval-every"),
        pytest.param("  deterministic: false", "  deterministic: true", "/", id="eval-mode"),
        pytest.param("gravity=moon]", "gravity=mars]", "/", id="eval-perturbations"),
    ],
)
def test_a_change_rehashes_exactly_the_affected_runs(
    tmp_path: Path, old: str, new: str, affected: str
) -> None:
    before = hashes(tmp_path, VALID)
    after = hashes(tmp_path, edit(VALID, old, new))
    assert changed(before, after) == {name for name in before if affected in name}


def test_one_action_mode_hashes_as_the_deterministic_key_says_and_more_modes_rehash(
    tmp_path: Path,
) -> None:
    """A single mode is the short key's meaning, spelled either way, so studies written before
    ``modes`` keep their hashes; a second mode, or another headline, is another evaluation."""
    sampled = hashes(tmp_path, VALID)  # deterministic: false
    assert hashes(tmp_path, edit(VALID, "  deterministic: false", "  modes: [sampled]")) == sampled
    mean = hashes(tmp_path, edit(VALID, "  deterministic: false", "  deterministic: true"))
    assert hashes(tmp_path, edit(VALID, "  deterministic: false", "  modes: [mean]")) == mean
    assert hashes(tmp_path, edit(VALID, "  deterministic: false\n", "")) == mean
    two = hashes(tmp_path, edit(VALID, "  deterministic: false", "  modes: [authors, mean]"))
    swapped = hashes(tmp_path, edit(VALID, "  deterministic: false", "  modes: [mean, authors]"))
    assert changed(mean, two) == changed(two, swapped) == set(mean)
    run = plan_of(tmp_path, edit(VALID, "  deterministic: false", "  modes: [authors, mean]")).runs[
        0
    ]
    assert run.evaluation.action_modes == ("authors", "mean")
    assert run.final_prefixes == (("authors", "final"), ("mean", "final_mean"))
    assert run.run_plan().evaluation.modes == ("authors", "mean")
    single = plan_of(tmp_path, VALID).runs[0]
    assert single.final_prefixes == (("sampled", "final"),)
    assert "modes" not in single.to_dict()["evaluation"]


def test_seed_and_training_perturbation_are_part_of_the_hash(tmp_path: Path) -> None:
    before = hashes(tmp_path, VALID)
    after = hashes(tmp_path, edit(VALID, "seeds: 2", "seeds: [0, 5]"))
    renamed = {name.replace("seed=5", "seed=1"): h for name, h in after.items()}
    assert changed(before, renamed) == {name for name in before if name.endswith("seed=1")}
    more = hashes(tmp_path, edit(VALID, "gravity=0.5]", "gravity=0.5, gravity=0.75]"))
    assert len(more) == len(before) * 3 // 2
    assert all(more[name] == h for name, h in before.items())  # the old runs keep their hashes


@pytest.mark.parametrize(
    ("old", "new"),
    [
        pytest.param("name: demo", "name: other", id="name"),
        pytest.param("output: out/demo", "output: elsewhere", id="output"),
        pytest.param(
            "tracking: sqlite:///somewhere/mlflow.db",
            "tracking: http://localhost:5000",
            id="tracking",
        ),
        pytest.param(
            "  kind: ray\n  address: auto\n  resources: {num_cpus: 1}",
            "  kind: local\n  workers: 3",
            id="executor",
        ),
        pytest.param("seeds: 2", "seeds: 2\narithmetic: portable", id="arithmetic"),
    ],
)
def test_bookkeeping_does_not_change_hashes(tmp_path: Path, old: str, new: str) -> None:
    assert hashes(tmp_path, VALID) == hashes(tmp_path, edit(VALID, old, new))


def test_canonical_json() -> None:
    assert (
        canonical_json({"b": (1, 2.5), "a": None, "c": True}) == '{"a":null,"b":[1,2.5],"c":true}'
    )
    assert canonical_json(0.1 + 0.2) == "0.30000000000000004"
    with pytest.raises(TypeError, match="cannot hash a set"):
        canonical_json({"a": {1, 2}})
    with pytest.raises(TypeError):
        canonical_json({1: "non-string key"})


def test_plan_refuses_duplicate_runs(tmp_path: Path) -> None:
    run = plan_of(tmp_path, MINIMAL).runs[0]
    with pytest.raises(ValueError, match="two runs share a name"):
        Plan("x", (run, run))


# ---------------------------------------------------------------------------------------------
# The plan table
# ---------------------------------------------------------------------------------------------


def render(table: object) -> str:
    console = Console(file=io.StringIO(), width=200, markup=False, color_system=None)
    console.print(table)
    assert isinstance(console.file, io.StringIO)
    return console.file.getvalue()


def test_plan_table(tmp_path: Path) -> None:
    text = edit(VALID, "gravity=0.5]", '"gravity=[0,0,-1.62]"]')
    plan = plan_of(tmp_path, text)
    table = plan_table(plan)
    headers = [column.header for column in table.columns]
    assert headers == ["run", "algorithm", "env", "perturbation", "seed", "budget", "status"]
    assert table.row_count == len(plan.runs)
    out = render(table)
    assert "ppo/Pendulum-v1/gravity=[0,0,-1.62]/seed=0" in out  # brackets are not markup
    assert "50 episodes" in out
    assert "2000 steps" in out
    assert out.count(" new ") == len(plan.runs)


def test_plan_table_statuses_by_name_or_hash(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, VALID)
    first, second = plan.runs[:2]
    out = render(plan_table(plan, {first.name: "FINISHED", second.config_hash: "FAILED"}))
    rows = {line.split()[1]: line for line in out.splitlines() if "seed=" in line}
    assert "FINISHED" in rows[first.name]
    assert "FAILED" in rows[second.name]
    assert out.count(" new ") == len(plan.runs) - 2


# ---------------------------------------------------------------------------------------------
# The shipped studies
# ---------------------------------------------------------------------------------------------


def test_quickstart_study() -> None:
    spec = load_study(STUDIES / "quickstart.yaml")
    plan = expand(spec)
    assert len(plan.runs) == 9
    assert {run.algorithm for run in plan.runs} == {"gppo", "ppo", "ddpg"}
    assert spec.seeds == (0, 1, 2)
    assert spec.perturbations.train == ("nominal",)
    assert spec.perturbations.evaluate == ("nominal", "gravity=0.5", "gravity=1.5")
    assert spec.evaluation.episodes == 10
    assert spec.executor == LocalExecutor(kind="local", workers=2)
    # DDPG's cells, the longest, come first in each seed's turn.
    assert [run.algorithm for run in plan.runs[:3]] == ["ddpg", "gppo", "ppo"]
    assert next(run for run in plan.runs if run.algorithm == "ddpg").config.hidden == (64, 64)
    gppo = next(run for run in plan.runs if run.algorithm == "gppo")
    assert gppo.config.value_hidden == (8,)
    assert gppo.config.num_inducing == 128
    assert gppo.config.rollout_steps == 256


def test_the_second_edition_of_the_paper_comparison_pairs_two_protocols() -> None:
    """GPPO and PPO under the authors' protocol and under ours, 5 seeds, each final evaluation
    in the authors' mode (the headline) and with the mean action, at nominal and Moon gravity."""
    spec = load_study(STUDIES / "paper-cpu-2.yaml")
    plan = expand(spec)
    assert len(plan.runs) == 4 * 2 * 5
    entries = {a.key: (a.name, a.preset or "ours") for a in spec.algorithms}
    assert entries == {
        "gppo-authors": ("gppo", "authors"),
        "ppo-authors": ("ppo", "authors"),
        "gppo": ("gppo", "ours"),
        "ppo": ("ppo", "ours"),
    }
    assert spec.seeds == (0, 1, 2, 3, 4)
    assert spec.evaluation.action_modes == ("authors", "mean")
    assert spec.evaluation.episodes == 100
    assert spec.perturbations.evaluate == ("nominal", "gravity=moon")
    authors = next(r for r in plan.runs if r.shown == "gppo-authors" and r.env_id == "Walker2d-v5")
    assert authors.config.component_draw == "shared"
    assert authors.config.sample_noise == "latent"
    assert authors.final_prefixes == (("authors", "final"), ("mean", "final_mean"))


def test_paper_study() -> None:
    spec = load_study(STUDIES / "paper.yaml")
    plan = expand(spec)
    assert len(plan.runs) == 3 * 3 * 2
    budgets = {run.env_id: run.budget for run in plan.runs}
    assert budgets == {
        "Walker2d-v5": Budget(10_000, "episodes"),
        "Humanoid-v5": Budget(15_000, "episodes"),
    }
    assert spec.perturbations.evaluate == ("nominal", "gravity=0.5", "gravity=1.5", "gravity=moon")
    assert spec.evaluation.episodes == 100
    assert isinstance(spec.executor, LocalExecutor)
    gppo = next(run for run in plan.runs if run.algorithm == "gppo")
    assert gppo.config == get_algorithm("gppo").make_config()
    assert "gppo/Walker2d-v5/nominal/seed=2" in {run.name for run in plan.runs}


# ---------------------------------------------------------------------------------------------
# The evaluation grid
# ---------------------------------------------------------------------------------------------

GRID = """\
name: grid
seeds: 1
algorithms: [{name: ppo}]
environments:
  - id: InvertedPendulum-v5
    steps: 1000
  - id: Pendulum-v1
    steps: 1000
evaluate_grid:
  gravity: [0.5, 1, 2.0]
  mass: [0.5, 1]
  episodes: 4
  environments: [InvertedPendulum-v5]
"""


def test_the_grid_is_every_combination_of_its_scales(tmp_path: Path) -> None:
    spec = load_study(write(tmp_path, GRID))
    grid = spec.evaluate_grid
    assert grid is not None
    assert grid.axes == {"gravity": (0.5, 1.0, 2.0), "mass": (0.5, 1.0)}
    assert grid.points() == [
        ("gravity=0.5,mass=0.5", {"gravity": 0.5, "mass": 0.5}),
        ("gravity=0.5", {"gravity": 0.5, "mass": 1.0}),
        ("mass=0.5", {"gravity": 1.0, "mass": 0.5}),
        ("nominal", {"gravity": 1.0, "mass": 1.0}),
        ("gravity=2,mass=0.5", {"gravity": 2.0, "mass": 0.5}),
        ("gravity=2", {"gravity": 2.0, "mass": 1.0}),
    ]
    runs = {run.env_id: run for run in expand(spec).runs}
    assert runs["InvertedPendulum-v5"].eval_grid == tuple(text for text, _ in grid.points())
    assert runs["InvertedPendulum-v5"].grid_episodes == 4
    plan = runs["InvertedPendulum-v5"].run_plan()
    assert [str(p) for p in plan.evaluation.grid] == list(runs["InvertedPendulum-v5"].eval_grid)
    assert plan.evaluation.grid_episodes == 4
    assert runs["Pendulum-v1"].eval_grid == ()
    assert runs["Pendulum-v1"].run_plan().evaluation.grid == ()


def test_the_grid_rehashes_only_the_runs_it_covers(tmp_path: Path) -> None:
    without = hashes(tmp_path, GRID.split("evaluate_grid:")[0])
    with_grid = hashes(tmp_path, GRID)
    assert changed(without, with_grid) == {"ppo/InvertedPendulum-v5/nominal/seed=0"}
    more_episodes = hashes(tmp_path, edit(GRID, "  episodes: 4", "  episodes: 5"))
    assert changed(with_grid, more_episodes) == {"ppo/InvertedPendulum-v5/nominal/seed=0"}


@pytest.mark.parametrize(
    ("old", "new", "field", "needle", "part"),
    [
        pytest.param("[0.5, 1]", "[0.5, -1]", "evaluate_grid.mass.1", "mass:", "greater than 0",
                     id="negative"),
        pytest.param("[0.5, 1]", "[0.5, .inf]", "evaluate_grid.mass.1", "mass:", "finite",
                     id="infinite"),
        pytest.param("[0.5, 1]", "[0.5, '1']", "evaluate_grid.mass.1", "mass:", "valid number",
                     id="text"),
        pytest.param("[0.5, 1, 2.0]", "[0.5, 1, 1.0]", "evaluate_grid.gravity.2", "gravity:",
                     "listed twice", id="twice"),
        pytest.param("[0.5, 1, 2.0]", "[]", "evaluate_grid.gravity", "gravity:",
                     "at least one scale", id="empty-axis"),
        pytest.param("  gravity: [0.5, 1, 2.0]\n  mass: [0.5, 1]\n", "", "evaluate_grid",
                     "evaluate_grid:", "at least one parameter", id="no-axis"),
        pytest.param("  mass:", "  mas:", "evaluate_grid.mas", "mas:", "did you mean 'mass'",
                     id="unknown-key"),
        pytest.param("  episodes: 4", "  episodes: 0", "evaluate_grid.episodes", "episodes:",
                     "greater than 0", id="episodes"),
        pytest.param("[InvertedPendulum-v5]", "[Hopper-v5]", "evaluate_grid.environments.0",
                     "[Hopper-v5]", "not one of the study's environments", id="other-env"),
        # Pendulum-v1 takes a gravity scale but no mass: refused at the mass scale, at load.
        pytest.param("  environments: [InvertedPendulum-v5]\n", "", "evaluate_grid.mass.0",
                     "mass:", "not a MuJoCo env", id="mass-on-pendulum"),
    ],
)  # fmt: skip
def test_a_bad_grid_is_one_line_naming_its_field(
    tmp_path: Path, old: str, new: str, field: str, needle: str, part: str
) -> None:
    text = edit(GRID, old, new)
    path, err = load_error(tmp_path, text)
    assert str(err).startswith(f"{path}:{line_of(text, needle)}: {field}: "), str(err)
    assert part in str(err)


# ---------------------------------------------------------------------------------------------
# One algorithm several times, under labels
# ---------------------------------------------------------------------------------------------

LABELLED = """\
name: ablation
seeds: 1
algorithms:
  - {name: ppo}
  - {name: ppo, label: ppo-small, overrides: {hidden: [8]}}
  - {name: ppo, label: ppo-tiny-lr, overrides: {policy_lr: 0.00001}}
environments: [{id: Pendulum-v1, steps: 1000}]
"""


def test_labelled_entries_of_one_algorithm_are_runs_of_their_own(tmp_path: Path) -> None:
    plan = plan_of(tmp_path, LABELLED)
    assert [r.name for r in plan.runs] == [
        "ppo/Pendulum-v1/nominal/seed=0",
        "ppo-small/Pendulum-v1/nominal/seed=0",
        "ppo-tiny-lr/Pendulum-v1/nominal/seed=0",
    ]
    assert {r.algorithm for r in plan.runs} == {"ppo"}
    assert [r.shown for r in plan.runs] == ["ppo", "ppo-small", "ppo-tiny-lr"]
    assert plan.runs[1].config.hidden == (8,)
    assert len(set(plan.hashes)) == 3
    # The unlabelled entry hashes as it did before labels existed.
    unlabelled = edit(LABELLED, "  - {name: ppo, label: ppo-small, overrides: {hidden: [8]}}\n", "")
    unlabelled = edit(
        unlabelled, "  - {name: ppo, label: ppo-tiny-lr, overrides: {policy_lr: 0.00001}}\n", ""
    )
    assert plan_of(tmp_path, unlabelled).runs[0].config_hash == plan.runs[0].config_hash


def test_a_label_is_part_of_the_hash_so_equal_configs_stay_apart(tmp_path: Path) -> None:
    text = edit(LABELLED, "label: ppo-small, overrides: {hidden: [8]}", "label: ppo-same")
    plan = plan_of(tmp_path, text)
    assert plan.runs[0].config == plan.runs[1].config
    assert plan.runs[0].config_hash != plan.runs[1].config_hash


@pytest.mark.parametrize(
    ("old", "new", "field", "part"),
    [
        pytest.param("label: ppo-small, ", "", "algorithms.1.name", "'ppo' is listed twice",
                     id="unlabelled-twice"),
        pytest.param("label: ppo-tiny-lr", "label: ppo-small", "algorithms.2.label",
                     "'ppo-small' is listed twice", id="label-twice"),
        pytest.param("label: ppo-small", "label: ppo/small", "algorithms.1.label",
                     "letters, digits", id="label-slash"),
    ],
)  # fmt: skip
def test_entries_the_study_cannot_tell_apart_are_refused(
    tmp_path: Path, old: str, new: str, field: str, part: str
) -> None:
    _, error = load_error(tmp_path, edit(LABELLED, old, new))
    assert f"{field}: " in str(error)
    assert part in str(error)


def test_an_option_added_later_keeps_the_hashes_of_runs_made_before_it(tmp_path: Path) -> None:
    """GPPO's ``truncation`` came after runs had been recorded: at its default (how those runs
    computed) it is not hashed, so they are still found as finished; set, it rehashes."""
    text = (
        "name: t\nseeds: 1\nalgorithms: [{name: gppo}]\n"
        "environments: [{id: Pendulum-v1, steps: 9}]\n"
    )
    (default,) = plan_of(tmp_path, text).runs
    assert default.config.truncation == "bootstrap"
    assert "truncation" not in default.to_dict()["config"]
    assert hashed_config("gppo", default.config_fields()) == default.to_dict()["config"]
    (terminate,) = plan_of(
        tmp_path, edit(text, "{name: gppo}", "{name: gppo, overrides: {truncation: terminate}}")
    ).runs
    assert terminate.to_dict()["config"]["truncation"] == "terminate"
    assert terminate.config_hash != default.config_hash


def test_gppo_ablation_study_changes_one_thing_per_row() -> None:
    """Each labelled row differs from ``gppo-before`` in exactly the one setting it names."""
    plan = expand(load_study(STUDIES / "gppo-ablation.yaml"))
    assert len(plan.runs) == 3 * 3
    configs = {run.shown: run.config_fields() for run in plan.runs if run.seed == 0}
    before = configs.pop("gppo-before")
    assert before["jitter"] == 0.01
    changed = {
        label: {k for k in config if config[k] != before[k]} for label, config in configs.items()
    }
    assert changed == {
        "gppo-jitter": {"jitter"},
        "gppo-terminate": {"truncation"},
    }


def test_the_second_ablation_study_has_the_value_mean_row_and_the_authors_preset() -> None:
    plan = expand(load_study(STUDIES / "gppo-ablation-protocol.yaml"))
    assert len(plan.runs) == 2 * 3
    configs = {run.shown: run.config_fields() for run in plan.runs if run.seed == 0}
    first = {
        run.shown: run.config_fields()
        for run in expand(load_study(STUDIES / "gppo-ablation.yaml")).runs
    }
    before = first["gppo-before"]
    mean = configs["gppo-value-mean"]
    assert {k for k in mean if mean[k] != before[k]} == {"value_estimate"}
    authors = configs["gppo-authors"]
    assert authors["architecture"] == "shared_trunk"
    assert authors["kl_weight"] == "per_minibatch"
    assert authors["action_handling"] == "raw"


# ---------------------------------------------------------------------------------------------
# What is read: regular files of a sane size and depth; what is quoted: excerpts
# ---------------------------------------------------------------------------------------------


def _load_in_a_process(path: Path) -> subprocess.CompletedProcess[str]:
    """``load_study(path)`` in a process of its own, so that a loader that reads forever or
    waits on a pipe fails this test by its timeout instead of hanging the suite."""
    code = (
        "import sys\n"
        "from gppo.spec import StudyFileError, load_study\n"
        "try:\n"
        "    load_study(sys.argv[1])\n"
        "except StudyFileError as err:\n"
        "    print(err)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    ("make", "said"),
    [
        pytest.param(lambda tmp: Path("/dev/zero"), "a device, pipe or socket", id="dev-zero"),
        pytest.param(
            lambda tmp: (os.mkfifo(tmp / "pipe.yaml"), tmp / "pipe.yaml")[1],
            "a device, pipe or socket",
            id="named-pipe",
        ),
        pytest.param(lambda tmp: tmp, "a folder", id="folder"),
    ],
)
def test_a_study_file_that_is_not_a_regular_file_is_refused_unread(
    tmp_path: Path, make: Any, said: str
) -> None:
    path = make(tmp_path)
    done = _load_in_a_process(path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{path}: not a regular file ({said})"


def test_a_study_file_past_a_mebibyte_is_refused(tmp_path: Path) -> None:
    text = MINIMAL + "# " + "x" * (1 << 20) + "\n"
    _, err = load_error(tmp_path, text)
    assert str(err) == f"{tmp_path / 'study.yaml'}: larger than 1024 KiB: not a study file"


def test_nesting_past_fifty_levels_is_one_line_not_a_recursion_error(tmp_path: Path) -> None:
    text = MINIMAL + "x: " + "[" * 400 + "]" * 400 + "\n"
    _, err = load_error(tmp_path, text)
    assert "nested more than 50 levels deep" in str(err)
    assert err.line == 5
    ok = MINIMAL.replace("[{name: ppo}]", "[{name: ppo, overrides: {hidden: [64, 64]}}]")
    load_study(write(tmp_path, ok))  # a study's own depth (5) passes


@pytest.mark.parametrize(
    ("old", "new"),
    [
        pytest.param("name: mini", "name: " + "a" * 500_000, id="name"),
        pytest.param("Pendulum-v1", "P" * 500_000, id="env-id"),
    ],
)
def test_a_long_value_is_quoted_as_an_excerpt(tmp_path: Path, old: str, new: str) -> None:
    """The error line quotes 60 characters of a value, and says how long it is."""
    _, err = load_error(tmp_path, edit(MINIMAL, old, new))
    assert len(str(err)) < 400, str(err)[:400]
    assert "...[500,002 characters]" in str(err)


def test_masking_a_password_takes_linear_time_in_a_long_word() -> None:
    """A long word without ``://`` was tried as a URI scheme at every letter (quadratic: a
    900 KB study-file value took minutes to mask). In a process of its own, against a timeout
    far above what the linear scan takes, so a quadratic scan fails instead of hanging."""
    code = "from gppo.uris import redact; assert redact('a' * 3_000_000 + ' h://u:p@x') .endswith('h://u:***@x')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("uri", "said"),
    [
        pytest.param("http://[::1", "not a valid URL (Invalid IPv6 URL)", id="ipv6"),
        pytest.param("http://host:99999", "Port out of range", id="port"),
        pytest.param("sqlite:///:memory:", "a sqlite store in memory", id="memory"),
        pytest.param("sqlite://", "a sqlite store in memory", id="sqlite-no-path"),
        pytest.param("ftp://u:secret@h/x", "'ftp://u:***@h/x' is not an MLflow URI", id="scheme"),
    ],
)
def test_a_tracking_uri_that_cannot_serve_is_refused_at_load(
    tmp_path: Path, uri: str, said: str
) -> None:
    _, err = load_error(tmp_path, f"tracking: '{uri}'\n" + MINIMAL)
    assert err.field == "tracking"
    assert said in str(err)
    assert "secret" not in str(err)
