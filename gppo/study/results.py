"""A study's runs in MLflow as tidy pandas frames: the one reader of MLflow on the report path.

Runs are selected by the *current* plan's config hashes: the runner keeps FINISHED
runs of older configs of a cell, so a cell's result is the latest FINISHED run whose
``gppo.config_hash`` tag is the plan's hash for it; planned cells without one are listed with
the status of their latest attempt (FAILED, KILLED, RUNNING) or as ``missing``.

What is read per FINISHED run: the final evaluation summaries (``final/<pert>/return_mean``,
``return_std``, ``length_mean``, ``distance_mean``) from the run's latest metrics, and those of
each further action mode of the study's evaluation (``final_<mode>/<pert>/...``); the
per-episode final returns from its ``evaluation.csv`` artifact (or, if that cannot be read,
nothing per episode and a problem noted); for a cell evaluated on the study's robustness grid
(``evaluate_grid``; the plan's ``eval_grid``), each grid point's summaries
(``grid/<point>/return_mean``, ``return_std``, ``length_mean``, ``distance_mean``), a point
without its mean return left out with a problem noted; the training returns' history
``train/episode_return`` (one point per episode, in order, so a point's position is its episode
number) and ``train/episode_length`` beside it; and for GPPO the uncertainty and calibration
histories. Artifacts of a sqlite store
are read from the study folder next to the database, so a study folder copied elsewhere
reports offline, with the same numbers.
"""

from __future__ import annotations

import hashlib
import io
import logging
import math
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import pandas as pd
from mlflow.entities import Run

from gppo.analysis.frames import (
    CELL_COLUMNS,
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    FINAL_COLUMNS,
    GPPO_UNCERTAINTY,
    GRID_AXES,
    GRID_COLUMNS,
    MODE_COLUMNS,
    TRAIN_LENGTH,
    TRAIN_RETURN,
    TRAINING_COLUMNS,
    StudyFrames,
    empty_frame,
)
from gppo.envs.perturbations import gravity_scale
from gppo.errors import UsageError
from gppo.study.plan import Plan, RunSpec, canonical_json
from gppo.study.provenance import git_provenance, package_versions
from gppo.study.spec import StudySpec
from gppo.study.tracking import (
    HASH,
    Store,
    metric_key,
    role_filter,
    run_arithmetic,
    run_arithmetic_mode,
    run_numerics,
    run_tag,
    run_versions,
    sqlite_path,
)
from gppo.uris import redact

log = logging.getLogger(__name__)

#: ``on_stage(message)``: hears what is being read, a line per stage (the CLI prints it).
StageSink = Callable[[str], None]
#: Packages whose versions decide the report's statistics (the runs' own are in their tags).
REPORT_PACKAGES = ("gppo-study", "rliable", "arch", "numpy", "scipy", "pandas", "matplotlib")
#: The final evaluation's summary metrics of each perturbation: ``final/<pert>/<stat>``, and
#: the grid's of each point: ``grid/<point>/<stat>``.
_FINAL_STATS = ("return_mean", "return_std", "length_mean", "distance_mean")
#: A grid point's scales per axis, by its canonical string.
GridScales = dict[str, dict[str, float]]


def resolve_store(spec: StudySpec, store: str | None) -> str:
    """The MLflow URI to read: ``store`` (a study folder, a ``.db`` file or a URI) or the
    study's own.

    Raises:
        UsageError: ``store`` is a path that does not exist.
    """
    if store is None:
        return spec.tracking_uri
    if "://" in store:
        return store
    path = Path(store)
    if path.is_dir():
        path = path / "mlflow.db"
    if not path.is_file():
        raise UsageError(f"--store {store}: no MLflow sqlite store there (expected mlflow.db)")
    return f"sqlite:///{path.resolve().as_posix()}"


def study_hash(plan: Plan) -> str:
    """One hash for the whole study: of its cells' config hashes, sorted (16 hex digits)."""
    text = canonical_json(sorted(plan.hashes))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _pick(runs: list[Run]) -> tuple[str, Run | None]:
    """A cell's status and the run that holds its result (the latest FINISHED, if any)."""
    if not runs:
        return "missing", None
    finished = [r for r in runs if r.info.status == "FINISHED"]
    if finished:
        return "FINISHED", max(finished, key=lambda r: r.info.start_time or 0)
    latest = max(runs, key=lambda r: r.info.start_time or 0)
    return str(latest.info.status), None


class _Reader:
    """Reads the selected runs' metrics, histories and artifacts into rows."""

    def __init__(self, store: Store, experiment_artifacts: str) -> None:
        self.store = store
        self.db = sqlite_path(store.uri)
        self.experiment_artifacts = experiment_artifacts.rstrip("/")
        self.problems: list[str] = []

    def history(self, run: Run, key: str) -> list[tuple[int, int, float]]:
        """``(step, timestamp, value)`` of every point of a metric, in logging order."""
        points = self.store.metric_history(run.info.run_id, key)
        return sorted((int(m.step), int(m.timestamp), float(m.value)) for m in points)

    def artifact_text(self, run: Run, name: str) -> str | None:
        """A run's text artifact, or None if it cannot be read."""
        local = self._local_artifact_dir(run)
        try:
            if local is not None:
                return (local / name).read_text(encoding="utf-8")
            with tempfile.TemporaryDirectory() as tmp:
                path = self.store.download_artifact(run.info.run_id, name, tmp)
                return path.read_text(encoding="utf-8")
        except Exception as err:  # a missing or unreadable artifact costs its rows, not the report
            log.debug("cannot read %s of run %s: %s", name, run.info.run_id, err)
            return None

    def _local_artifact_dir(self, run: Run) -> Path | None:
        """The run's artifact folder on this disk, for a sqlite store's file artifacts.

        A study folder copied elsewhere keeps the absolute artifact paths of its old place in
        the database, so a path that does not exist is looked up again under the folder of
        the database, where the runner keeps artifacts (``<output>/artifacts``)."""
        uri = run.info.artifact_uri or ""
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


def _cell_row(run: RunSpec, status: str, picked: Run | None) -> dict[str, Any]:
    metrics = picked.data.metrics if picked is not None else {}
    return {
        "name": run.name,
        "algorithm": run.shown,
        "env": run.env_id,
        "train_perturbation": run.perturbation,
        "seed": run.seed,
        "config_hash": run.config_hash,
        "status": status,
        "run_id": picked.info.run_id if picked is not None else "",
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
    run: RunSpec, picked: Run, reader: _Reader, prefix: str, names: Sequence[str]
) -> Iterator[tuple[str, dict[str, float]]]:
    """``(name, {stat: value})`` for each evaluation variant or grid point ``names`` whose
    ``<prefix>/<name>/return_mean`` the run logged (:data:`_FINAL_STATS`, NaN where a stat is
    missing); a missing mean return is a problem, and the name is left out."""
    metrics = picked.data.metrics
    for text in names:
        values = {s: metrics.get(metric_key(prefix, text, s), math.nan) for s in _FINAL_STATS}
        if math.isnan(values["return_mean"]):
            key = metric_key(prefix, text, "return_mean")
            reader.problems.append(f"run {run.name} ({picked.info.run_id}) has no metric {key}")
            continue
        yield text, values


def _final_rows(
    run: RunSpec, picked: Run, reader: _Reader, prefix: str = "final"
) -> list[dict[str, Any]]:
    return [
        {
            **_keys(run),
            "run_id": picked.info.run_id,
            "eval_perturbation": text,
            "gravity_scale": gravity_scale(run.env_id, text),
            **values,
        }
        for text, values in _summaries(run, picked, reader, prefix, run.eval_perturbations)
    ]


def _mode_rows(
    run: RunSpec, picked: Run, reader: _Reader, headline: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """The final evaluation's rows in each action mode (:data:`MODE_COLUMNS`); the headline
    mode's are ``headline``, already read."""
    rows = []
    for mode, prefix in run.final_prefixes:
        found = headline if prefix == "final" else _final_rows(run, picked, reader, prefix)
        rows += [{**row, "mode": mode} for row in found]
    return rows


def _grid_rows(
    run: RunSpec, picked: Run, reader: _Reader, scales: GridScales
) -> list[dict[str, Any]]:
    """One row per point of the run's grid (:data:`~gppo.analysis.frames.GRID_COLUMNS`)."""
    return [
        {
            **_keys(run),
            "run_id": picked.info.run_id,
            "grid_point": point,
            **{axis: float(scales[point].get(axis, 1.0)) for axis in GRID_AXES},
            **values,
        }
        for point, values in _summaries(run, picked, reader, "grid", run.eval_grid)
    ]


def _episode_frame(run: RunSpec, picked: Run, reader: _Reader) -> pd.DataFrame | None:
    text = reader.artifact_text(picked, "evaluation.csv")
    if text is None:
        reader.problems.append(
            f"run {run.name} ({picked.info.run_id}): evaluation.csv could not be read; "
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


def _curve_frames(
    run: RunSpec, picked: Run, reader: _Reader, training: list[pd.DataFrame]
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


def _concat(frames: Sequence[pd.DataFrame], columns: Sequence[str]) -> pd.DataFrame:
    return pd.concat(frames, ignore_index=True) if frames else empty_frame(columns)


def _versions(picked: Sequence[Run]) -> dict[str, list[str]]:
    out: dict[str, set[str]] = {}
    for run in picked:
        for package, version in run_versions(run).items():
            out.setdefault(package, set()).add(version)
    return {k: sorted(v) for k, v in sorted(out.items())}


def _numerics(picked: Sequence[Run]) -> dict[str, list[str]]:
    """Per algorithm (entry label), the distinct machine-dependent arithmetic its runs used
    (``name=value``)."""
    out: dict[str, set[str]] = {}
    for run in picked:
        algorithm = run_tag(run, "label", run_tag(run, "algorithm", "unknown"))
        for name, value in run_numerics(run).items():
            out.setdefault(algorithm, set()).add(f"{name}={value}")
    return {k: sorted(v) for k, v in sorted(out.items())}


def _arithmetic(picked: Sequence[Run]) -> dict[str, Any]:
    """The arithmetic modes of the runs (``gppo.arithmetic``), with how many runs used each,
    and the CPUs they ran on (model and the flags the libraries choose kernels by)."""
    modes: dict[str, int] = {}
    cpus: set[str] = set()
    for run in picked:
        mode = run_arithmetic_mode(run)
        modes[mode] = modes.get(mode, 0) + 1
        described = run_arithmetic(run)
        if "cpu" in described:
            cpus.add(f"{described['cpu']} ({described.get('cpu_flags', 'flags unknown')})")
    return {"modes": dict(sorted(modes.items())), "cpus": sorted(cpus)}


def _provenance(
    spec: StudySpec, plan: Plan, uri: str, cells: pd.DataFrame, picked: Sequence[Run]
) -> dict[str, Any]:
    def tag_values(name: str) -> list[str]:
        return sorted({run_tag(r, name, "unknown") for r in picked})

    mode_of = {r.info.run_id: run_arithmetic_mode(r) for r in picked}

    return {
        "study": spec.name,
        "study_file": None if spec.source is None else str(spec.source.resolve()),
        "study_hash": study_hash(plan),
        "planned_runs": len(plan.runs),
        "evaluation": spec.evaluation.hashed(),
        **(
            {"evaluate_grid": spec.evaluate_grid.model_dump(mode="json")}
            if spec.evaluate_grid is not None
            else {}
        ),
        "tracking_uri": redact(_absolute(uri)),
        "git_commits": tag_values("git_commit"),
        "numerics": _numerics(picked),
        "arithmetic": _arithmetic(picked),
        "git_dirty": tag_values("git_dirty"),
        "python": tag_values("python"),
        "run_versions": _versions(picked),
        "report_versions": package_versions(REPORT_PACKAGES),
        **{f"report_{k}": v for k, v in git_provenance().items()},
        "runs": [
            {
                "name": row.name,
                "status": row.status,
                "run_id": row.run_id,
                **({"arithmetic": mode_of[row.run_id]} if row.run_id in mode_of else {}),
            }
            for row in cells.itertuples()
        ],
    }


def _absolute(uri: str) -> str:
    """``uri``, with a relative sqlite path made absolute (it is relative to this process's
    working directory, which the provenance of a report does not record)."""
    db = sqlite_path(uri)
    if db is None or db.is_absolute():
        return uri
    return f"sqlite:///{db.resolve().as_posix()}"


def load_results(
    spec: StudySpec, plan: Plan, uri: str | None = None, on_stage: StageSink | None = None
) -> StudyFrames:
    """Read a study's results from MLflow into :class:`~gppo.analysis.frames.StudyFrames`.

    Args:
        spec: the study.
        plan: its expansion; cells are matched by config hash.
        uri: the store to read (default: the study's ``tracking_uri``). A sqlite store that
            does not exist is read as empty; it is not created.
        on_stage: hears a line per stage.
    """
    uri = uri or spec.tracking_uri
    say = on_stage or (lambda message: None)
    db = sqlite_path(uri)
    experiment = None
    store: Store | None = None
    if db is None or db.is_file():
        store = Store(uri)
        experiment = store.find_experiment(spec.name)
    grouped: dict[str, list[Run]] = {}
    if store is not None and experiment is not None:
        say(f"searching {redact(uri)} for the runs of study {spec.name!r}")
        for run in store.runs(str(experiment.experiment_id), role_filter("cell")):
            grouped.setdefault(run.data.tags.get(HASH, ""), []).append(run)
    picks = [(cell, *_pick(grouped.get(cell.config_hash, []))) for cell in plan.runs]
    cells = pd.DataFrame(
        [_cell_row(cell, status, picked) for cell, status, picked in picks],
        columns=list(CELL_COLUMNS),
    )
    finished = [(cell, picked) for cell, _, picked in picks if picked is not None]
    final_rows: list[dict[str, Any]] = []
    mode_rows: list[dict[str, Any]] = []
    grid_rows: list[dict[str, Any]] = []
    grid = spec.evaluate_grid
    scales: GridScales = dict(grid.points()) if grid is not None else {}
    episodes: list[pd.DataFrame] = []
    curves: list[pd.DataFrame] = []
    training: list[pd.DataFrame] = []
    problems: list[str] = []
    if store is not None and experiment is not None and finished:
        reader = _Reader(store, str(experiment.artifact_location))
        say(f"reading {len(finished)} finished runs of {len(plan.runs)} planned")
        for i, (cell, picked) in enumerate(finished, 1):
            finals = _final_rows(cell, picked, reader)
            final_rows += finals
            mode_rows += _mode_rows(cell, picked, reader, finals)
            grid_rows += _grid_rows(cell, picked, reader, scales)
            frame = _episode_frame(cell, picked, reader)
            if frame is not None:
                episodes.append(frame)
            curves += _curve_frames(cell, picked, reader, training)
            if i % 50 == 0 and i < len(finished):
                say(f"  {i}/{len(finished)} runs read")
        problems = reader.problems
    return StudyFrames(
        study=spec.name,
        cells=cells,
        final=pd.DataFrame(final_rows, columns=list(FINAL_COLUMNS)),
        episodes=_concat(episodes, EPISODE_COLUMNS),
        curves=_concat(curves, CURVE_COLUMNS),
        algorithms=tuple(a.key for a in spec.algorithms),
        envs=tuple(e.id for e in spec.environments),
        train_perturbations=spec.perturbations.train,
        eval_perturbations=spec.perturbations.evaluate,
        provenance=_provenance(spec, plan, uri, cells, [p for _, p in finished]),
        problems=tuple(problems),
        grid=pd.DataFrame(grid_rows, columns=list(GRID_COLUMNS)),
        grid_axes=tuple(grid.axes) if grid is not None else (),
        grid_episodes=grid.episodes if grid is not None else 0,
        training=_concat(training, TRAINING_COLUMNS),
        modes=pd.DataFrame(mode_rows, columns=list(MODE_COLUMNS)),
        action_modes=spec.evaluation.action_modes,
        entries={a.key: (a.name, a.preset or "ours") for a in spec.algorithms},
    )
