"""The study's answer on its MLflow parent run: headline metrics and the report as artifacts.

After ``gppo-study run`` and ``gppo-study report`` the study's parent run (``gppo.role =
'study'``) carries, as metrics, the numbers a reader of the MLflow UI looks for first:

- ``iqm/<algorithm>/<task>/<variant>`` with ``iqm_low/...`` and ``iqm_high/...``: the IQM over
  seeds of the runs' final mean returns under each evaluation variant and its stratified
  bootstrap CI, exactly the report's robustness table (whose reference-variant rows are the
  final table);
- ``grid_worst_iqm/<algorithm>/<task>`` and ``grid_mean_iqm/...``, each with ``_low`` and
  ``_high``, for a study with an evaluation grid: the IQM over seeds of each run's worst case
  over the grid (the minimum of its points' mean returns) and of its mean over the grid, as the
  report's grid table;
- ``p_improvement/<x>/<y>`` with ``p_improvement_low/...`` and ``p_improvement_high/...``:
  P(a run of x beats a run of y) averaged over the tasks both have, as the report's
  improvement table's "all tasks" row;
- ``seeds_needed/<x>/<y>/<task>``: the seeds per algorithm at which x's and y's IQM intervals
  would be expected to separate (:mod:`gppo.analysis.seeds_needed`; left out where even the
  largest count searched does not), and ``seeds_separation/<x>/<y>/<task>``, the share of
  simulated studies of that largest count that separate, as the report's seeds table.

After ``run`` the CIs are a draft (``report --quick``'s resamples, :func:`answer_study`);
after ``report`` they are the report's. Names go through
:func:`~gppo.tracking.tags.metric_key` like the cells' own (``gravity=0.5`` is written
``gravity:0.5``). The numbers come from the report's own estimators
(:mod:`gppo.analysis.summary`) with the same settings and seed, so they are the report's
numbers, not a second computation of them.

Recomputed, not appended: MLflow has no call that deletes a metric point, and what its UI and
``get_run``/``search_runs`` show for a key is the point with the highest step, then the latest
timestamp. Every publication logs at step 0 with a later timestamp, so the value shown is the
newest computation's, and the history never gains a second step to draw as a curve. A value
that did not change is not logged again. Tags ``gppo.answer.*`` say what the numbers were
computed from (finished runs, resamples, seed, by which command).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from gppo.analysis import grid, seeds_needed, summary
from gppo.analysis.frames import StudyFrames
from gppo.analysis.scores import reference_perturbation
from gppo.analysis.settings import Settings
from gppo.spec.plan import Plan
from gppo.spec.study_spec import StudySpec
from gppo.tracking.records import MetricPoint
from gppo.tracking.store import Store
from gppo.tracking.tags import metric_key, role_filter, tag

log = logging.getLogger(__name__)

#: The step every headline metric is logged at (see the module docstring).
STEP = 0
#: The improvement table's row that averages over tasks.
ALL_TASKS = "all tasks"
#: Report files that are not the report itself (another command's sub-report).
_NOT_LOGGED = ("tuning",)


@dataclass(frozen=True)
class Answer:
    """A study's headline numbers as MLflow metrics, and what they were computed from."""

    metrics: Mapping[str, float]
    tags: Mapping[str, str]


def headline(frames: StudyFrames, settings: Settings, by: str) -> Answer:
    """The headline metrics of ``frames`` (see the module docstring), computed by the report's
    estimators with ``settings``; ``by`` names the command (``run``, ``report``)."""
    metrics: dict[str, float] = {}
    cells = summary.cell_estimates(frames, settings)
    robust = summary.robustness_estimates(frames, settings, cells)
    for r in robust.itertuples():
        if r.runs:
            for name, value in (("iqm", r.iqm), ("iqm_low", r.low), ("iqm_high", r.high)):
                key = metric_key(name, str(r.algorithm), str(r.label), str(r.eval_perturbation))
                metrics[key] = float(value)
    if not frames.grid.empty:
        for r in grid.grid_estimates(frames, settings).itertuples():
            for quantity, name in (("worst", "grid_worst"), ("grid_mean", "grid_mean")):
                for suffix in ("", "_low", "_high"):
                    key = metric_key(f"{name}_iqm{suffix}", str(r.algorithm), str(r.label))
                    metrics[key] = float(getattr(r, f"{quantity}_iqm{suffix}"))
    improvement = summary.improvement_estimates(frames, settings)
    for r in improvement[improvement["task"] == ALL_TASKS].itertuples():
        for name, value in (
            ("p_improvement", r.point),
            ("p_improvement_low", r.low),
            ("p_improvement_high", r.high),
        ):
            metrics[metric_key(name, str(r.x), str(r.y))] = float(value)
    seeds = seeds_needed.seeds_data(frames, reference_perturbation(frames), settings)
    for r in seeds.itertuples():
        where = (str(r.first), str(r.second), str(r.task))
        metrics[metric_key("seeds_separation", *where)] = float(r.separation_at_largest)
        if r.seeds:
            metrics[metric_key("seeds_needed", *where)] = float(r.seeds)
    tags = {
        tag("answer.by"): by,
        tag("answer.runs"): str(len(frames.finished)),
        tag("answer.reps"): str(settings.reps),
        tag("answer.seed"): str(settings.seed),
    }
    return Answer({k: v for k, v in metrics.items() if not math.isnan(v)}, tags)


def study_parent_run(store: Store, study: str) -> str | None:
    """The id of study ``study``'s parent run in ``store`` (``None``: the study has none)."""
    experiment_id = store.find_experiment(study)
    if experiment_id is None:
        return None
    found = store.runs(experiment_id, role_filter("study"))
    return found[0].run_id if found else None


def publish(store: Store, run_id: str, answer: Answer, report: Path | None = None) -> int:
    """Put ``answer`` on the run ``run_id`` (and, if given, the report folder ``report`` as its
    artifacts, ``report.html`` at the top); returns how many metric values changed.

    Each metric is logged at :data:`STEP` with a timestamp after every earlier point of it, so
    it is the value MLflow shows; one equal to the shown value is left alone.
    """
    run = store.get_run(run_id)
    shown = {} if run is None else run.metrics
    stamp = int(time.time() * 1000)
    changed = [
        MetricPoint(key, value, stamp, STEP)
        for key, value in sorted(answer.metrics.items())
        if shown.get(key) != value
    ]
    store.log_batch(run_id, changed, tags=answer.tags)
    if report is not None:
        for entry in sorted(report.iterdir()):
            if entry.name in _NOT_LOGGED:
                continue
            if entry.is_dir():
                store.log_artifacts(run_id, entry, entry.name)
            else:
                store.log_artifact(run_id, entry)
    return len(changed)


def publish_answer(
    uri: str, frames: StudyFrames, settings: Settings, by: str, report: Path | None = None
) -> str | None:
    """Compute the answer of ``frames`` and put it on the study's parent run in the store at
    ``uri``; returns a line saying what was done, or ``None`` when there is nothing to answer
    (no finished run) or no parent run to carry it."""
    if frames.finished.empty or frames.final.empty:
        return None
    store = Store(uri)
    run_id = study_parent_run(store, frames.study)
    if run_id is None:
        return None
    answer = headline(frames, settings, by)
    changed = publish(store, run_id, answer, report)
    what = " and the report as artifacts" if report is not None else ""
    return (
        f"the study's parent run {run_id} carries {len(answer.metrics)} headline metrics "
        f"({changed} changed){what}"
    )


def answer_study(spec: StudySpec, plan: Plan) -> str | None:
    """Read study ``spec``'s runs from its store and put a draft of its answer on its parent run,
    as ``gppo-study run`` does when the study ends; see :func:`publish_answer`.

    The draft takes ``report --quick``'s 2,000 bootstrap resamples (a fraction of a second per
    algorithm, where the report's 50,000 take seconds): its IQMs are the report's exactly (a
    point estimate does not depend on the resamples), its CI bounds those of ``report --quick``;
    ``gppo-study report`` replaces them with its own, and ``gppo.answer.reps`` says which.
    """
    from gppo.analysis.report import QUICK_REPS
    from gppo.tracking.results import load_results

    frames = load_results(spec, plan)
    return publish_answer(spec.tracking_uri, frames, Settings(reps=QUICK_REPS), "run")
