"""One FINISHED run of a study read into the tidy frames' rows: its final evaluations (per
action mode), its grid points, its per-episode evaluation table and its curves (see
:mod:`gppo.tracking.results` for what is read from where)."""

from __future__ import annotations

import io
import logging
import math
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import pandas as pd

from gppo.analysis.frames import (
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    GPPO_UNCERTAINTY,
    GRID_AXES,
    TRAIN_LENGTH,
    TRAIN_RETURN,
    TRAINING_COLUMNS,
)
from gppo.envs.perturbations import gravity_scale
from gppo.spec.plan import RunSpec
from gppo.tracking.records import RunRecord
from gppo.tracking.store import Store
from gppo.tracking.tags import metric_key
from gppo.uris import sqlite_path

log = logging.getLogger(__name__)

#: The final evaluation's summary metrics of each perturbation: ``final/<pert>/<stat>``, and
#: the grid's of each point: ``grid/<point>/<stat>``.
_FINAL_STATS = ("return_mean", "return_std", "length_mean", "distance_mean")

#: A grid point's scales per axis, by its canonical string.
GridScales = dict[str, dict[str, float]]


class RunReader:
    """Reads the selected runs' metrics, histories and artifacts into rows."""

    def __init__(self, store: Store, experiment_artifacts: str) -> None:
        self.store = store
        self.db = sqlite_path(store.uri)
        self.experiment_artifacts = experiment_artifacts.rstrip("/")
        self.problems: list[str] = []

    def history(self, run: RunRecord, key: str) -> list[tuple[int, int, float]]:
        """``(step, timestamp, value)`` of every point of a metric, in logging order."""
        points = self.store.metric_history(run.run_id, key)
        return sorted((m.step, m.timestamp, m.value) for m in points)

    def artifact_text(self, run: RunRecord, name: str) -> str | None:
        """A run's text artifact, or None if it cannot be read."""
        local = self._local_artifact_dir(run)
        try:
            if local is not None:
                return (local / name).read_text(encoding="utf-8")
            with tempfile.TemporaryDirectory() as tmp:
                path = self.store.download_artifact(run.run_id, name, tmp)
                return path.read_text(encoding="utf-8")
        except Exception as err:  # a missing or unreadable artifact costs its rows, not the report
            log.debug("cannot read %s of run %s: %s", name, run.run_id, err)
            return None

    def _local_artifact_dir(self, run: RunRecord) -> Path | None:
        """The run's artifact folder on this disk, for a sqlite store's file artifacts.

        A study folder copied elsewhere keeps the absolute artifact paths of its old place in
        the database, so a path that does not exist is looked up again under the folder of
        the database, where the runner keeps artifacts (``<output>/artifacts``)."""
        uri = run.artifact_uri or ""
        parsed = urlparse(uri)
        if parsed.scheme not in ("file", "") or self.db is None:
            return None
        path = Path(unquote(parsed.path))
        if path.exists():
            return path
        base = urlparse(self.experiment_artifacts)
        prefix = unquote(base.path).rstrip("/") + "/"
        relative = unquote(parsed.path)
        if relative.startswith(prefix):
            return self.db.parent / "artifacts" / relative[len(prefix) :]
        return path


def cell_row(run: RunSpec, status: str, picked: RunRecord | None) -> dict[str, Any]:
    metrics = picked.metrics if picked is not None else {}
    return {
        "name": run.name,
        "algorithm": run.shown,
        "env": run.env_id,
        "train_perturbation": run.perturbation,
        "seed": run.seed,
        "config_hash": run.config_hash,
        "status": status,
        "run_id": picked.run_id if picked is not None else "",
        "budget_unit": run.budget_unit,
        "budget_amount": run.budget_amount,
        "eval_episodes": run.evaluation.episodes,
        "env_steps": metrics.get("train/env_steps", math.nan),
        "train_episodes": metrics.get("train/total_episodes", math.nan),
    }


def _keys(run: RunSpec) -> dict[str, Any]:
    """A run's identity in the tidy frames; ``algorithm`` is the study's name for its entry
    (its label where it has one)."""
    return {
        "algorithm": run.shown,
        "env": run.env_id,
        "train_perturbation": run.perturbation,
        "seed": run.seed,
    }


def _summaries(
    run: RunSpec, picked: RunRecord, reader: RunReader, prefix: str, names: Sequence[str]
) -> Iterator[tuple[str, dict[str, float]]]:
    """``(name, {stat: value})`` for each evaluation variant or grid point ``names`` whose
    ``<prefix>/<name>/return_mean`` the run logged (:data:`_FINAL_STATS`, NaN where a stat is
    missing); a missing mean return is a problem, and the name is left out."""
    metrics = picked.metrics
    for text in names:
        values = {s: metrics.get(metric_key(prefix, text, s), math.nan) for s in _FINAL_STATS}
        if math.isnan(values["return_mean"]):
            key = metric_key(prefix, text, "return_mean")
            reader.problems.append(f"run {run.name} ({picked.run_id}) has no metric {key}")
            continue
        yield text, values


def final_rows_of(
    run: RunSpec, picked: RunRecord, reader: RunReader, prefix: str = "final"
) -> list[dict[str, Any]]:
    return [
        {
            **_keys(run),
            "run_id": picked.run_id,
            "eval_perturbation": text,
            "gravity_scale": gravity_scale(run.env_id, text),
            **values,
        }
        for text, values in _summaries(run, picked, reader, prefix, run.eval_perturbations)
    ]


def mode_rows_of(
    run: RunSpec, picked: RunRecord, reader: RunReader, headline: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """The final evaluation's rows in each action mode (:data:`MODE_COLUMNS`); the headline
    mode's are ``headline``, already read."""
    rows = []
    for mode, prefix in run.final_prefixes:
        found = headline if prefix == "final" else final_rows_of(run, picked, reader, prefix)
        rows += [{**row, "mode": mode} for row in found]
    return rows


def grid_rows_of(
    run: RunSpec, picked: RunRecord, reader: RunReader, scales: GridScales
) -> list[dict[str, Any]]:
    """One row per point of the run's grid (:data:`~gppo.analysis.frames.GRID_COLUMNS`)."""
    return [
        {
            **_keys(run),
            "run_id": picked.run_id,
            "grid_point": point,
            **{axis: float(scales[point].get(axis, 1.0)) for axis in GRID_AXES},
            **values,
        }
        for point, values in _summaries(run, picked, reader, "grid", run.eval_grid)
    ]


def episode_frame(run: RunSpec, picked: RunRecord, reader: RunReader) -> pd.DataFrame | None:
    text = reader.artifact_text(picked, "evaluation.csv")
    if text is None:
        reader.problems.append(
            f"run {run.name} ({picked.run_id}): evaluation.csv could not be read; "
            "its per-episode returns are left out"
        )
        return None
    frame = pd.read_csv(io.StringIO(text), dtype={"perturbation": str})
    frame = frame.rename(columns={"perturbation": "eval_perturbation"})
    for key, value in _keys(run).items():
        frame[key] = value
    return frame[list(EPISODE_COLUMNS)]


def _training_frame(
    run: RunSpec,
    returns: Sequence[tuple[int, int, float]],
    lengths: Sequence[tuple[int, int, float]],
) -> pd.DataFrame | None:
    """Each training episode's return and length, paired in logging order (the tracker logs
    both for each episode, a timestamp apart per step, so the k-th points of the two
    histories are one episode); ``None`` when the run logged no lengths or a different count."""
    if not returns or len(returns) != len(lengths):
        return None
    frame = pd.DataFrame(
        {
            "episode": range(1, len(returns) + 1),
            "env_steps": [step for step, _, _ in returns],
            "return": [value for _, _, value in returns],
            "length": [int(value) for _, _, value in lengths],
        }
    )
    for name, value in _keys(run).items():
        frame[name] = value
    return frame[list(TRAINING_COLUMNS)]


def curve_frames(
    run: RunSpec, picked: RunRecord, reader: RunReader, training: list[pd.DataFrame]
) -> list[pd.DataFrame]:
    """The run's curves (:data:`CURVE_COLUMNS`); its training episodes go into ``training``."""
    keys = [TRAIN_RETURN, *(GPPO_UNCERTAINTY if run.algorithm == "gppo" else ())]
    out = []
    for key in keys:
        points = reader.history(picked, key)
        if key == TRAIN_RETURN:
            episodes = _training_frame(run, points, reader.history(picked, TRAIN_LENGTH))
            if episodes is not None:
                training.append(episodes)
        if not points:
            continue
        steps, _, values = zip(*points, strict=True)
        frame = pd.DataFrame({"env_steps": steps, "value": values})
        frame["episode"] = range(1, len(frame) + 1) if key == TRAIN_RETURN else math.nan
        frame["metric"] = key
        for name, value in _keys(run).items():
            frame[name] = value
        out.append(frame[list(CURVE_COLUMNS)])
    return out
