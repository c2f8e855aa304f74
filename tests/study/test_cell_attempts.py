"""A cell's second attempt in one session (a Ray task retried after its node died before the
cell's first saved state) continues the run the first attempt left RUNNING: one MLflow run per
cell, and no metric point logged twice.

Nothing is mocked: the cell runs through ``execute_run`` into a real sqlite store. The attempt
that died is the run the first attempt leaves behind: RUNNING, under the session's parent run,
with a prefix of each metric's history written (what its buffer had flushed).
"""

from __future__ import annotations

from pathlib import Path

import yaml
from mlflow.entities import Metric, ViewType
from mlflow.tracking import MlflowClient
from study_helpers import role_of

from gppo.spec.plan import RunSpec, expand
from gppo.spec.study_spec import load_study
from gppo.study.cell import execute_run
from gppo.study.session import TrackingContext
from gppo.tracking.store import Store
from gppo.tracking.tags import cell_tags, study_tags

#: Metrics that measure wall time, which no second attempt reproduces.
TIMED = ("sps", "time/")
PROVENANCE = {"git_commit": "0" * 40, "git_dirty": "False", "study": "attempts"}


def _cell(tmp_path: Path) -> RunSpec:
    study = {
        "name": "attempts",
        "output": str(tmp_path / "out"),
        "seeds": 1,
        "algorithms": [{"name": "ppo", "overrides": {"rollout_steps": 64, "hidden": [16, 16]}}],
        "environments": [{"id": "Pendulum-v1", "steps": 1024, "num_envs": 2}],
        "perturbations": {"train": ["nominal"], "evaluate": ["nominal", "gravity=0.5"]},
        "evaluation": {"episodes": 2, "every": 256, "periodic_episodes": 1},
        "checkpoint": {"every": None},
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    (run,) = expand(load_study(path)).runs
    return run


def _session(store: Store, name: str) -> TrackingContext:
    experiment = store.experiment(name)
    parent = store.create_run(experiment, study_tags(PROVENANCE), name)
    return TrackingContext(store.uri, experiment, parent, PROVENANCE)


def _histories(client: MlflowClient, run_id: str) -> dict[str, list[Metric]]:
    run = client.get_run(run_id)
    return {
        key: sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp))
        for key in run.data.metrics
    }


def _untimed(histories: dict[str, list[Metric]]) -> dict[str, list[tuple[int, float]]]:
    return {
        key: [(m.step, m.value) for m in points]
        for key, points in histories.items()
        if not key.startswith(TIMED) and "/time/" not in key
    }


def test_a_retry_before_the_first_state_continues_the_same_run(tmp_path: Path) -> None:
    run = _cell(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    store, client = Store(uri), MlflowClient(uri)

    reference = execute_run(run, _session(store, "reference"))
    assert reference.status == "FINISHED", reference.error
    expected = _histories(client, reference.run_id)
    assert len(expected["train/episode_return"]) >= 4  # enough points for a prefix to matter

    # The first attempt: its run, RUNNING under the session's parent, with the first half of
    # each history written before its process died.
    context = _session(store, "retried")
    died = store.create_run(
        context.experiment_id, cell_tags(run, context.parent_run_id, PROVENANCE), run.name
    )
    store.log_batch(died, [m for points in expected.values() for m in points[: len(points) // 2]])

    second = execute_run(run, context)
    assert second.status == "FINISHED", second.error
    assert second.run_id == died, "the retry made a second MLflow run instead of continuing"
    runs = client.search_runs([context.experiment_id], run_view_type=ViewType.ALL)
    cells = [r for r in runs if role_of(r) == "cell"]
    assert [(r.info.run_id, r.info.status) for r in cells] == [(died, "FINISHED")]
    # Every point once, none missing, the same values as the run that was never interrupted.
    assert _untimed(_histories(client, died)) == _untimed(expected)
    assert second.final_returns == reference.final_returns
