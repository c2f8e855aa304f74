"""What many tests need of a study: a tiny study file written into a folder, and its runs read
back from its MLflow store as MLflow itself holds them (a real ``MlflowClient`` on the real
sqlite file, not the project's own :class:`~gppo.tracking.store.Store`, so that a test checks
what a user browsing the store would see).

The tag names come from :mod:`gppo.tracking.tags`, never spelled by hand.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mlflow.entities import Run, ViewType
from mlflow.tracking import MlflowClient

from gppo.tracking.tags import ROLE, role_filter, tag

#: Per-algorithm hyperparameter overrides small enough for a run of a few hundred steps.
TINY_OVERRIDES: dict[str, dict[str, Any]] = {
    "ppo": {"rollout_steps": 64, "minibatch_size": 64, "epochs": 2, "hidden": [16, 16]},
    "ddpg": {
        "start_steps": 200,
        "update_after": 100,
        "update_every": 50,
        "batch_size": 32,
        "hidden": [32, 32],
        "report_every": 100,
    },
    "gppo": {
        "rollout_steps": 64,
        "minibatch_size": 64,
        "epochs": 2,
        "num_inducing": 8,
        "num_sigma_points": 4,
    },
}


def flow(overrides: dict[str, Any]) -> str:
    """``overrides`` as a study file's flow mapping: ``{rollout_steps: 64, hidden: [16, 16]}``."""
    return "{" + ", ".join(f"{key}: {json.dumps(value)}" for key, value in overrides.items()) + "}"


#: Tiny PPO and GPPO hyperparameters for a study file's ``overrides`` (flow mappings): a cell
#: of a few hundred Pendulum-v1 steps trains in about a second. This GPPO has two sigma points
#: where the engine tests' has four, as the studies that use it always had.
TINY_PPO = flow(TINY_OVERRIDES["ppo"])
TINY_GPPO = flow(TINY_OVERRIDES["gppo"] | {"num_sigma_points": 2})
#: A study's ``algorithms`` lines: tiny PPO and tiny GPPO.
PPO_AND_GPPO = (
    f"  - {{name: ppo, overrides: {TINY_PPO}}}\n  - {{name: gppo, overrides: {TINY_GPPO}}}"
)

#: A tiny study on Pendulum-v1 (2 envs) with local workers; :func:`write_study` fills it in.
TINY_STUDY = """\
name: {name}
output: {output}
seeds: {seeds}
{extra}algorithms:
{algorithms}
environments:
  - {{id: Pendulum-v1, steps: {steps}, num_envs: 2}}
perturbations: {{train: [nominal], evaluate: {evaluate}}}
evaluation: {evaluation}
executor: {{kind: local, workers: {workers}}}
"""


def write_study(
    folder: Path,
    *,
    name: str = "tiny",
    algorithms: str | None = None,
    seeds: int = 2,
    steps: int = 400,
    evaluate: str = "[nominal, gravity=0.5]",
    evaluation: str = "{episodes: 2}",
    workers: int = 2,
    extra: str = "",
) -> Path:
    """Write a tiny study to ``folder/study.yaml`` and return its path; its output folder is
    ``folder/out``.

    Args:
        folder: where the file goes (a test's ``tmp_path``).
        name: the study's name (its MLflow experiment).
        algorithms: the ``algorithms`` list's lines; default one :data:`TINY_PPO` entry.
        seeds, steps, workers: the seed count, the budget in env steps, the local workers.
        evaluate: the evaluation perturbations (a flow sequence).
        evaluation: the ``evaluation`` section (a flow mapping).
        extra: more top-level lines (each ending in a newline), before ``algorithms``.
    """
    path = folder / "study.yaml"
    path.write_text(
        TINY_STUDY.format(
            name=name,
            output=folder / "out",
            seeds=seeds,
            extra=extra,
            algorithms=algorithms or f"  - {{name: ppo, overrides: {TINY_PPO}}}",
            steps=steps,
            evaluate=evaluate,
            evaluation=evaluation,
            workers=workers,
        )
    )
    return path


def store_uri(output: Path) -> str:
    """The MLflow store of a study whose output folder is ``output`` (its default sqlite file)."""
    return f"sqlite:///{output / 'mlflow.db'}"


def study_runs(
    output: Path, study: str, role: str | None = None, deleted: bool = False
) -> list[Run]:
    """The runs of study ``study`` in the store under ``output``, as MLflow holds them.

    Args:
        output: the study's output folder (``<tmp_path>/out``).
        study: the study's name (its MLflow experiment).
        role: only runs of this role (``study``, ``cell``, ``tuning``, ``trial``).
        deleted: also the soft-deleted runs.
    """
    client = MlflowClient(store_uri(output))
    experiment = client.get_experiment_by_name(study)
    assert experiment is not None, f"no experiment {study!r} in {output}"
    return list(
        client.search_runs(
            [experiment.experiment_id],
            role_filter(role) if role is not None else "",
            run_view_type=ViewType.ALL if deleted else ViewType.ACTIVE_ONLY,
            max_results=10_000,
        )
    )


def role_of(run: Run) -> str:
    """A run's ``gppo.role`` tag (empty if it has none)."""
    return str(run.data.tags.get(ROLE, ""))


def tag_of(run: Run, name: str) -> str:
    """The value of gppo's tag ``name`` (``seed``, ``trial``, ...) on ``run``."""
    return str(run.data.tags[tag(name)])
