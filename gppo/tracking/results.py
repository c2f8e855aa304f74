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

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from gppo.analysis.frames import (
    CELL_COLUMNS,
    CURVE_COLUMNS,
    EPISODE_COLUMNS,
    FINAL_COLUMNS,
    GRID_COLUMNS,
    MODE_COLUMNS,
    TRAINING_COLUMNS,
    StudyFrames,
    empty_frame,
)
from gppo.errors import UsageError
from gppo.spec.plan import Plan
from gppo.spec.study_spec import StudySpec
from gppo.tracking.records import RunRecord, cell_state
from gppo.tracking.report_provenance import report_provenance
from gppo.tracking.run_rows import (
    GridScales,
    RunReader,
    cell_row,
    curve_frames,
    episode_frame,
    final_rows_of,
    grid_rows_of,
    mode_rows_of,
)
from gppo.tracking.store import Store
from gppo.uris import redact, sqlite_path

#: ``on_stage(message)``: hears what is being read, a line per stage (the CLI prints it).
StageSink = Callable[[str], None]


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


def _concat(frames: Sequence[pd.DataFrame], columns: Sequence[str]) -> pd.DataFrame:
    return pd.concat(frames, ignore_index=True) if frames else empty_frame(columns)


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
    experiment_id: str | None = None
    store: Store | None = None
    if db is None or db.is_file():
        store = Store(uri)
        experiment_id = store.find_experiment(spec.name)
    grouped: dict[str, list[RunRecord]] = {}
    if store is not None and experiment_id is not None:
        say(f"searching {redact(uri)} for the runs of study {spec.name!r}")
        grouped = store.cell_runs(experiment_id)
    picks = [
        (cell, *cell_state(grouped.get(cell.config_hash, []), none="missing")) for cell in plan.runs
    ]
    cells = pd.DataFrame(
        [cell_row(cell, status, picked) for cell, status, picked in picks],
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
    if store is not None and experiment_id is not None and finished:
        reader = RunReader(store, store.experiment_artifacts(experiment_id))
        say(f"reading {len(finished)} finished runs of {len(plan.runs)} planned")
        for i, (cell, picked) in enumerate(finished, 1):
            finals = final_rows_of(cell, picked, reader)
            final_rows += finals
            mode_rows += mode_rows_of(cell, picked, reader, finals)
            grid_rows += grid_rows_of(cell, picked, reader, scales)
            frame = episode_frame(cell, picked, reader)
            if frame is not None:
                episodes.append(frame)
            curves += curve_frames(cell, picked, reader, training)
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
        provenance=report_provenance(spec, plan, uri, cells, [p for _, p in finished]),
        problems=tuple(problems),
        grid=pd.DataFrame(grid_rows, columns=list(GRID_COLUMNS)),
        grid_axes=tuple(grid.axes) if grid is not None else (),
        grid_episodes=grid.episodes if grid is not None else 0,
        training=_concat(training, TRAINING_COLUMNS),
        modes=pd.DataFrame(mode_rows, columns=list(MODE_COLUMNS)),
        action_modes=spec.evaluation.action_modes,
        entries={a.key: (a.name, a.preset or "ours") for a in spec.algorithms},
    )
