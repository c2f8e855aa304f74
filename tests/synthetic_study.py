"""A synthetic finished study, in a second instead of hours: a study file and a real MLflow
sqlite store that looks like a finished ``gppo-study run`` of it (the plan's runs with the
runner's tags, params, metrics and artifacts), for the tests that read stores (results, report)
and ``benchmarks/report_speed.py``."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from gppo.analysis.frames import GPPO_UNCERTAINTY, TRAIN_RETURN
from gppo.envs.perturbations import gravity_scale, parse_perturbation
from gppo.spec.plan import RunSpec, expand
from gppo.spec.study_spec import load_study
from gppo.tracking.records import MetricPoint
from gppo.tracking.store import Store
from gppo.tracking.tags import cell_tags, flatten, metric_key, study_tags

#: An evaluation grid over gravity and friction on Walker2d-v5 (a study file's flow mapping).
GRID = "{gravity: [0.5, 1, 2], friction: [1, 2], episodes: 4, environments: [Walker2d-v5]}"


#: How good each algorithm is in the synthetic data (mean final return as a fraction of 1000).
_SKILL = {"gppo": 0.8, "ppo": 0.6, "ddpg": 0.4}


def write_study_file(
    root: Path,
    algorithms: Sequence[str] = ("gppo", "ppo"),
    envs: Sequence[str] = ("InvertedPendulum-v5",),
    train: Sequence[str] = ("nominal",),
    evaluate: Sequence[str] = ("nominal", "gravity=0.5", "gravity=1.5"),
    seeds: int = 3,
    eval_episodes: int = 10,
    steps: int = 10_000,
    grid: str | None = None,
) -> Path:
    """A study file for the synthetic store (output ``root/out``), as a researcher writes it;
    ``grid``: the ``evaluate_grid`` section's flow mapping, if any."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / "study.yaml"
    path.write_text(
        "name: synthetic\n"
        f"output: {root / 'out'}\n"
        f"seeds: {seeds}\n"
        "algorithms:\n" + "".join(f"  - name: {a}\n" for a in algorithms) + "environments:\n"
        "" + "".join(f"  - {{id: {e}, steps: {steps}}}\n" for e in envs) + "perturbations:\n"
        f"  train: [{', '.join(train)}]\n"
        f"  evaluate: [{', '.join(evaluate)}]\n"
        f"evaluation: {{episodes: {eval_episodes}}}\n"
        + (f"evaluate_grid: {grid}\n" if grid is not None else "")
    )
    return path


def _rng(run: RunSpec) -> np.random.Generator:
    digest = hashlib.sha256(run.name.encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def grid_return(run: RunSpec, point: str) -> float:
    """The synthetic mean return of a run at a grid point: lower the further the point's
    scales are from 1, with a dip of its own per seed at the grid's ``seed % points``-th point
    (so that runs have their worst case at different points)."""
    scales = parse_perturbation(point)
    far = sum(abs(math.log2(float(getattr(item, "scale", 1.0)))) for item in scales.items)
    dip = 300.0 if run.eval_grid.index(point) == run.seed % len(run.eval_grid) else 0.0
    return 1000 * _SKILL.get(run.algorithm, 0.5) - 100.0 * far - dip + 10.0 * run.seed


def _grid_metrics(run: RunSpec, stamp: int) -> list[MetricPoint]:
    """``grid/<point>/<stat>`` of one synthetic run, as a cell logs them (a distance only on
    locomotion tasks)."""
    metrics = []
    for point in run.eval_grid:
        values = {
            "return_mean": grid_return(run, point),
            "return_std": 5.0,
            "length_mean": 200.0 + run.eval_grid.index(point),
        }
        if not run.env_id.startswith("InvertedPendulum"):
            values["distance_mean"] = 0.5 + 0.1 * run.eval_grid.index(point)
        for stat, value in values.items():
            key = metric_key("grid", point, stat)
            metrics.append(MetricPoint(key, value, stamp, run.budget_amount))
    return metrics


def _run_data(
    run: RunSpec, train_episodes: int, curve_points: int
) -> tuple[list[MetricPoint], str, float]:
    """Metrics and evaluation.csv of one synthetic run; returns (metrics, csv, nominal mean)."""
    rng = _rng(run)
    skill = _SKILL.get(run.algorithm, 0.5) * (0.9 if run.perturbation != "nominal" else 1.0)
    steps = run.budget_amount
    stamp = 1_700_000_000_000
    metrics: list[MetricPoint] = []
    ends = np.sort(rng.integers(1, steps, size=train_episodes))
    progress = np.linspace(0.05, 1.0, train_episodes)
    returns = 1000 * skill * progress + rng.normal(0, 40, train_episodes)
    for i, (end, value) in enumerate(zip(ends, returns, strict=True)):
        metrics.append(MetricPoint(TRAIN_RETURN, float(value), stamp + i, int(end)))
    if run.algorithm == "gppo":
        for j, key in enumerate(GPPO_UNCERTAINTY):
            for k, step in enumerate(np.linspace(steps / curve_points, steps, curve_points)):
                value = 0.9 - 0.4 * k / curve_points if j < 2 else 0.5 + 0.4 * (j - 2)
                metrics.append(MetricPoint(key, value + rng.normal(0, 0.01), stamp + k, int(step)))
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["perturbation", "episode", "return", "length"])
    nominal = math.nan
    for text in run.eval_perturbations:
        scale = gravity_scale(run.env_id, text)
        shift = 1.0 if math.isnan(scale) else 1.0 - 0.3 * abs(1.0 - scale)
        ep = 1000 * skill * shift + rng.normal(0, 50, run.evaluation.episodes)
        lengths = rng.integers(100, 1000, run.evaluation.episodes)
        for i, (r, n) in enumerate(zip(ep, lengths, strict=True)):
            writer.writerow([text, i, repr(float(r)), int(n)])
        for stat, value in (
            ("return_mean", ep.mean()),
            ("return_std", ep.std()),
            ("length_mean", lengths.mean()),
        ):
            metrics.append(MetricPoint(metric_key("final", text, stat), float(value), stamp, steps))
        if text == "nominal":
            nominal = float(ep.mean())
    metrics += _grid_metrics(run, stamp)
    metrics.append(MetricPoint("train/env_steps", float(steps), stamp, steps))
    metrics.append(MetricPoint("train/total_episodes", float(train_episodes), stamp, steps))
    return metrics, out.getvalue(), nominal


def write_synthetic_study(
    root: Path,
    *,
    skip: Collection[str] = (),
    fail: Collection[str] = (),
    no_grid: Collection[str] = (),
    train_episodes: int = 40,
    curve_points: int = 10,
    **study: object,
) -> Path:
    """A study file plus a store holding one FINISHED run per cell, as the runner leaves it.

    Args:
        root: folder for ``study.yaml`` and the study's output ``out/``.
        skip: run names never run (missing cells).
        fail: run names whose only run FAILED (partial metrics, no evaluation).
        no_grid: run names that FINISHED without logging their grid metrics.
        train_episodes: training episodes logged per run.
        curve_points: points of each GPPO uncertainty history.
        **study: :func:`write_study_file`'s arguments.
    """
    path = write_study_file(root, **study)  # type: ignore[arg-type]
    spec = load_study(path)
    plan = expand(spec)
    store = Store(spec.tracking_uri)
    artifacts = (Path(spec.output).resolve() / "artifacts").as_uri()
    experiment = store.experiment(spec.name, artifacts)
    provenance = {"git_commit": "0" * 40, "git_dirty": "False", "study": spec.name}
    parent = store.create_run(experiment, study_tags(provenance), spec.name)
    for run in plan.runs:
        if run.name in skip:
            continue
        run_id = store.create_run(experiment, cell_tags(run, parent, provenance), run.name)
        metrics, evaluation, _ = _run_data(run, train_episodes, curve_points)
        if run.name in no_grid:
            metrics = [m for m in metrics if not m.key.startswith("grid/")]
        spec_dict = run.to_dict()
        params = flatten("", {"config": run.config_fields(), "budget": spec_dict["budget"]})
        if run.name in fail:
            store.log_batch(run_id, metrics[: train_episodes // 2], params)
            store.terminate(run_id, "FAILED")
            continue
        store.log_batch(run_id, metrics, params)
        store.log_text(run_id, json.dumps(spec_dict), "config.json")
        store.log_text(run_id, evaluation, "evaluation.csv")
        store.terminate(run_id, "FINISHED")
    store.terminate(parent, "FINISHED")
    return path
