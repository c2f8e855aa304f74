"""The tidy frames a report is computed from: what :mod:`gppo.tracking.results` reads from MLflow.

Analysis reads only these frames (docs/design.md: data flows one way), so a report can be computed
from any source that fills them: an MLflow store, a copied study folder, a test's synthetic data.
Every frame keys its rows by the cell: ``algorithm``, ``env``, ``train_perturbation`` (the
dynamics trained under, canonical string) and ``seed``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

#: The columns that identify a cell (one training run) in every frame.
CELL_KEYS = ("algorithm", "env", "train_perturbation", "seed")

#: Columns of :attr:`StudyFrames.cells`, one row per planned cell.
CELL_COLUMNS = (
    "name",  # the plan's run name, gppo/Walker2d-v5/nominal/seed=2
    *CELL_KEYS,
    "config_hash",  # the plan's hash of the cell's resolved config
    "status",  # FINISHED, FAILED, KILLED, RUNNING, SCHEDULED or missing (never run)
    "run_id",  # the MLflow run used (the latest FINISHED one), or "" if none
    "budget_unit",  # steps or episodes
    "budget_amount",  # the training budget in that unit
    "eval_episodes",  # planned final evaluation episodes per perturbation
    "env_steps",  # env steps trained (NaN unless FINISHED)
    "train_episodes",  # training episodes finished (NaN unless FINISHED)
)

#: Columns of :attr:`StudyFrames.final`, one row per FINISHED cell and evaluation perturbation.
FINAL_COLUMNS = (
    *CELL_KEYS,
    "run_id",
    "eval_perturbation",  # canonical string: nominal, gravity=0.5, gravity=moon, mass=1.2, ...
    "gravity_scale",  # |g| / the env's default |g| for a pure vertical gravity change, else NaN
    "return_mean",  # the final evaluation's mean return (MLflow final/<pert>/return_mean)
    "return_std",  # its std over episodes (population std, ddof 0)
    "length_mean",  # its mean episode length
    "distance_mean",  # its mean forward distance (x_position change; NaN without x_position)
)

#: Columns of :attr:`StudyFrames.modes`: a final evaluation summary in one action mode.
MODE_COLUMNS = (
    *FINAL_COLUMNS,
    "mode",  # mean, sampled or authors (gppo.choices.ActionMode)
)

#: Columns of :attr:`StudyFrames.episodes`, one row per final evaluation episode.
EPISODE_COLUMNS = (*CELL_KEYS, "eval_perturbation", "episode", "return", "length")

#: The axes a robustness grid can span, in the order a grid point names them.
GRID_AXES = ("gravity", "mass", "friction")

#: Columns of :attr:`StudyFrames.grid`, one row per FINISHED cell and point of the study's
#: robustness grid (``evaluate_grid``).
GRID_COLUMNS = (
    *CELL_KEYS,
    "run_id",
    "grid_point",  # the point's canonical perturbation string: gravity=0.5,friction=2; nominal
    "gravity",  # the point's scale on each axis; 1.0 on an axis the grid does not span
    "mass",
    "friction",
    "return_mean",  # the point's mean return (MLflow grid/<point>/return_mean)
    "return_std",  # its std over episodes (ddof 0)
    "length_mean",  # its mean episode length
    "distance_mean",  # its mean forward distance (NaN without x_position)
)

#: Columns of :attr:`StudyFrames.curves`, one row per point of a metric's training history.
CURVE_COLUMNS = (
    *CELL_KEYS,
    "metric",  # train/episode_return, uncertainty/policy_std, calibration/value_90, ...
    "env_steps",  # the env step the point was logged at
    "episode",  # for train/episode_return: the episode's number (1, 2, ...); else NaN
    "value",
)

#: Columns of :attr:`StudyFrames.training`, one row per training episode of a FINISHED cell.
TRAINING_COLUMNS = (
    *CELL_KEYS,
    "episode",  # the episode's number in the run (1, 2, ...)
    "env_steps",  # the env step at which it ended
    "return",
    "length",
)

#: Training metrics :attr:`StudyFrames.curves` holds.
TRAIN_RETURN = "train/episode_return"
#: Each training episode's length (read into :attr:`StudyFrames.training` with its return).
TRAIN_LENGTH = "train/episode_length"
GPPO_UNCERTAINTY = (
    "uncertainty/policy_std",
    "uncertainty/value_std",
    "calibration/value_50",
    "calibration/value_90",
)


def empty_frame(columns: Sequence[str]) -> pd.DataFrame:
    """A frame with the given columns and no rows."""
    return pd.DataFrame({column: pd.Series(dtype=object) for column in columns})


@dataclass(frozen=True)
class StudyFrames:
    """One study's results as tidy frames, plus the order things are shown in.

    Attributes:
        study: the study's name.
        cells: every planned cell with its status (:data:`CELL_COLUMNS`).
        final: final evaluation summaries of FINISHED cells (:data:`FINAL_COLUMNS`).
        episodes: per-episode final evaluation returns (:data:`EPISODE_COLUMNS`).
        curves: training histories (:data:`CURVE_COLUMNS`).
        algorithms, envs, train_perturbations, eval_perturbations: the study's own order.
        provenance: what produced the numbers (config hash, commits, versions, run ids, store).
        problems: one line per thing that could not be read (a missing metric or artifact).
        grid: the robustness grid's evaluation of FINISHED cells (:data:`GRID_COLUMNS`); no
            rows when the study has no grid.
        grid_axes: the axes the grid spans, in :data:`GRID_AXES` order; ``()`` without a grid.
        grid_episodes: evaluation episodes per grid point; 0 where not known.
        training: every training episode's return and length (:data:`TRAINING_COLUMNS`), for
            what the returns alone do not show (how far a policy walked in training,
            ``gppo.analysis.behaviour``); no rows where not read.
        modes: the final evaluation summaries in every action mode the study evaluates in
            (:data:`MODE_COLUMNS`; the headline mode's rows are :attr:`final`'s).
        action_modes: the study's action modes, the headline first; ``()`` where not known.
        entries: per row of :attr:`algorithms`, its algorithm and protocol (the entry's
            preset, or ``ours`` without one); empty where not known.
    """

    study: str
    cells: pd.DataFrame
    final: pd.DataFrame
    episodes: pd.DataFrame
    curves: pd.DataFrame
    algorithms: tuple[str, ...]
    envs: tuple[str, ...]
    train_perturbations: tuple[str, ...]
    eval_perturbations: tuple[str, ...]
    provenance: Mapping[str, Any] = field(default_factory=dict)
    problems: tuple[str, ...] = ()
    grid: pd.DataFrame = field(default_factory=lambda: empty_frame(GRID_COLUMNS))
    grid_axes: tuple[str, ...] = ()
    grid_episodes: int = 0
    training: pd.DataFrame = field(default_factory=lambda: empty_frame(TRAINING_COLUMNS))
    modes: pd.DataFrame = field(default_factory=lambda: empty_frame(MODE_COLUMNS))
    action_modes: tuple[str, ...] = ()
    entries: Mapping[str, tuple[str, str]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, columns in (
            ("cells", CELL_COLUMNS),
            ("final", FINAL_COLUMNS),
            ("episodes", EPISODE_COLUMNS),
            ("curves", CURVE_COLUMNS),
            ("grid", GRID_COLUMNS),
            ("training", TRAINING_COLUMNS),
            ("modes", MODE_COLUMNS),
        ):
            missing = [c for c in columns if c not in getattr(self, name).columns]
            if missing:
                raise ValueError(f"StudyFrames.{name} lacks the columns {missing}")
        ordered = tuple(a for a in GRID_AXES if a in self.grid_axes)
        if ordered != self.grid_axes:
            raise ValueError(
                f"StudyFrames.grid_axes {self.grid_axes}: each of {GRID_AXES} at most once, "
                "in that order"
            )
        if not self.grid.empty and not self.grid_axes:
            raise ValueError("StudyFrames.grid has rows but grid_axes names no axis")

    @property
    def finished(self) -> pd.DataFrame:
        """The FINISHED cells."""
        return self.cells[self.cells["status"] == "FINISHED"]

    @property
    def unfinished(self) -> pd.DataFrame:
        """The planned cells without a FINISHED run (failed, killed, running or never run)."""
        return self.cells[self.cells["status"] != "FINISHED"]
