"""The report's tables: each estimate frame as a :class:`Table`, raw values and formatted cells.

A :class:`Table` holds the raw numbers (``data``, what the CSV gets, every digit) and the
formatted cells (``display``, what Markdown, LaTeX and HTML get), formatted by
:mod:`gppo.analysis.formatting`; :mod:`gppo.analysis.table_formats` writes them out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from gppo.analysis.formatting import (
    EMPTY,
    PARTIAL_NOTE,
    interval,
    number,
    plus_minus,
    runs_cell,
    steps,
)
from gppo.analysis.scores import Matrix, Task


@dataclass(frozen=True)
class Table:
    """One table of the report.

    Attributes:
        name: the file stem (``final`` -> ``tables/final.md``, ``.tex``, ``.csv``).
        title: a one-line caption.
        data: the raw values, one column per quantity (the CSV).
        display: the formatted cells, one string per cell.
        notes: footnotes shown under the table.
    """

    name: str
    title: str
    data: pd.DataFrame
    display: pd.DataFrame
    notes: tuple[str, ...] = ()


def _csv_frame(data: pd.DataFrame) -> pd.DataFrame:
    """The raw frame with each :class:`Task` split into ``env`` and ``train_perturbation``."""
    if "task" not in data.columns or data.empty or not isinstance(data["task"].iloc[0], Task):
        return data
    out = data.copy()
    at = out.columns.get_loc("task")
    assert isinstance(at, int)
    out.insert(at, "env", [t.env for t in data["task"]])
    out.insert(at + 1, "train_perturbation", [t.train_perturbation for t in data["task"]])
    return out.drop(columns=["task"])


def final_table(final: pd.DataFrame) -> Table:
    """Final performance per algorithm x task."""
    has_gap = bool(final["og"].notna().any())
    has_tail = bool(final["tail_iqm"].notna().any())
    rows = []
    for r in final.itertuples():
        row = {
            "algorithm": r.algorithm,
            "task": r.label,
            "runs": runs_cell(r.runs, r.planned),
            "IQM [95% CI]": interval(r.iqm, r.iqm_low, r.iqm_high) if r.runs else "no finished run",
            "mean [95% CI]": interval(r.mean, r.mean_low, r.mean_high),
            "median [95% CI]": interval(r.median, r.median_low, r.median_high),
        }
        if has_gap:
            row["optimality gap [95% CI]"] = interval(r.og, r.og_low, r.og_high)
        if has_tail:
            row["end-of-training IQM [95% CI]"] = interval(
                r.tail_iqm, r.tail_iqm_low, r.tail_iqm_high
            )
        rows.append(row)
    notes = [PARTIAL_NOTE] if any(final["runs"] < final["planned"]) else []
    return Table(
        "final",
        "Final performance: IQM of the runs' final evaluation returns over seeds",
        _csv_frame(final),
        pd.DataFrame(rows),
        tuple(notes),
    )


def aggregate_table(aggregate: pd.DataFrame, matrix: Matrix) -> Table:
    """The normalised aggregates over tasks, per algorithm."""
    names = {"median": "median", "iqm": "IQM", "mean": "mean", "og": "optimality gap"}
    rows = []
    for algorithm, group in aggregate.groupby("algorithm", sort=False):
        row = {"algorithm": str(algorithm), "runs per task": str(int(group["runs"].iloc[0]))}
        for g in group.itertuples():
            row[f"{names[str(g.metric)]} [95% CI]"] = interval(g.point, g.low, g.high, 3)
        rows.append(row)
    notes = []
    dropped = {a: n for a, n in matrix.dropped.items() if n}
    if dropped:
        left = ", ".join(f"{a}: {n}" for a, n in dropped.items())
        notes.append(f"Runs left out to keep one run count per task ({left}).")
    return Table(
        "aggregate",
        f"Aggregate over {len(matrix.tasks)} task{'' if len(matrix.tasks) == 1 else 's'} "
        "(normalised scores)",
        aggregate,
        pd.DataFrame(rows),
        tuple(notes),
    )


def evaluation_table(evaluation: pd.DataFrame, reference: str) -> Table:
    """Evaluation mean ± std per algorithm x task, episodes of all seeds pooled."""
    rows = []
    for r in evaluation.itertuples():
        episodes = EMPTY if math.isnan(r.episodes) else str(int(r.episodes))
        rows.append(
            {
                "algorithm": r.algorithm,
                "task": r.label,
                "seeds": str(r.seeds),
                "episodes": episodes,
                f"return on {reference}, mean ± std": plus_minus(r.mean, r.std)
                if r.seeds
                else "no finished run",
            }
        )
    notes = []
    if (evaluation["source"] == "final metrics").any():
        notes.append(
            f"{EMPTY} episodes: evaluation.csv missing for a run; mean and std computed exactly "
            "from the runs' final mean and std."
        )
    return Table(
        "evaluation",
        f"Evaluation on {reference} dynamics: mean ± std of the returns of all episodes",
        _csv_frame(evaluation),
        pd.DataFrame(rows),
        tuple(notes),
    )


def robustness_table(robustness: pd.DataFrame, reference: str) -> Table:
    """Return under each evaluation perturbation, with the change from the reference."""
    rows = []
    for r in robustness.itertuples():
        change = EMPTY
        if not math.isnan(r.change) and r.eval_perturbation != reference:
            change = (
                f"{r.change:+.1f} ({r.change_pct:+.1f}%)"
                if math.isfinite(r.change_pct)
                else f"{r.change:+.1f}"
            )
        rows.append(
            {
                "algorithm": r.algorithm,
                "task": r.label,
                "evaluated on": r.eval_perturbation,
                "gravity scale": number(r.gravity_scale, 3),
                "runs": str(r.runs),
                "IQM [95% CI]": interval(r.iqm, r.low, r.high) if r.runs else "no finished run",
                "mean ± std over seeds": plus_minus(r.mean, r.std),
                f"IQM change from {reference}": change,
                "episode length": number(r.length, 0),
                "forward distance": number(r.distance, 2),
            }
        )
    notes = []
    if robustness["distance"].notna().any():
        notes.append(
            "episode length and forward distance: means over the runs' evaluation episodes; "
            "the distance is the task's x_position at the episode's end minus its start, so a "
            "return earned by standing still shows as a full-length episode near 0."
        )
    return Table(
        "robustness",
        "Robustness: final return under each evaluation perturbation",
        _csv_frame(robustness),
        pd.DataFrame(rows),
        tuple(notes),
    )


def training_distance_table(
    distance: pd.DataFrame, still: pd.DataFrame, finished: pd.DataFrame, reference: str
) -> Table:
    """Forward distance of the training episodes, bin by bin of env steps
    (:func:`gppo.analysis.behaviour.distance_over_training`): one row per algorithm and task,
    a column per bin, each cell ``distance m (mean length)``; and how many of the row's runs
    barely move at the final evaluation on ``reference`` (``still``:
    :func:`gppo.analysis.behaviour.still_runs`; ``finished``: the final frame's rows there)."""
    rows: dict[tuple[str, str], dict[str, str]] = {}
    for r in distance.itertuples():
        row = rows.setdefault((r.algorithm, r.label), {"algorithm": r.algorithm, "task": r.label})
        row[f"{steps(r.bin_start)}-{steps(r.bin_end)}"] = (
            f"{number(r.distance, 2)} ({number(r.length, 0)})"
        )
    done = finished.groupby(["algorithm", "env", "train_perturbation"]).size()
    for r in distance.drop_duplicates(["algorithm", "label"]).itertuples():
        of = int(done.get((r.algorithm, r.task.env, r.task.train_perturbation), 0))
        count = int(((still["algorithm"] == r.algorithm) & (still["label"] == r.label)).sum())
        rows[(r.algorithm, r.label)][f"still at the end ({reference})"] = f"{count} of {of}"
    display = pd.DataFrame(list(rows.values())).fillna(EMPTY)
    data = distance.drop(columns=["task"]).rename(columns={"label": "task"})
    notes = (
        "each cell: the training episodes that ended in that range of env steps, their mean "
        "forward distance in metres and, in brackets, their mean length in steps; the mean over "
        "the runs of each run's mean. The distance comes from the return (the task pays its "
        "forward velocity, 1 per healthy step and a small control cost), short by the control "
        "cost: under 0.05 m for a 1000-step episode. A policy that stands shows as long "
        "episodes near 0 m.",
        "still at the end: the runs whose final evaluation's mean forward distance is under "
        "1 m, of the row's finished runs (each is named in the Robustness section).",
    )
    return Table(
        "training_distance",
        "Walking in training: forward distance of the training episodes over the budget",
        data,
        display,
        notes,
    )


def grid_table(grid: pd.DataFrame, episodes: int) -> Table:
    """The robustness grid per algorithm x task: the worst case over the grid and the grid
    mean, aggregated over runs (:func:`gppo.analysis.grid.grid_estimates`).

    Args:
        grid: the grid estimates.
        episodes: evaluation episodes per grid point (a column when positive).
    """
    has_distance = bool(grid["worst_distance"].notna().any())
    rows = []
    for r in grid.itertuples():
        row = {"algorithm": r.algorithm, "task": r.label, "points": str(r.points)}
        if episodes > 0:
            row["episodes per point"] = str(episodes)
        row |= {
            "runs": str(r.runs),
            "worst case IQM [95% CI]": interval(r.worst_iqm, r.worst_iqm_low, r.worst_iqm_high)
            if r.runs
            else "no grid result",
            "worst case mean [95% CI]": interval(r.worst_mean, r.worst_mean_low, r.worst_mean_high),
            "grid mean IQM [95% CI]": interval(
                r.grid_mean_iqm, r.grid_mean_iqm_low, r.grid_mean_iqm_high
            ),
            "worst point": f"{r.worst_point} ({r.worst_point_runs}/{r.runs} runs)"
            if r.runs
            else EMPTY,
            "episode length at worst": number(r.worst_length, 0),
        }
        if has_distance:
            row["forward distance at worst"] = number(r.worst_distance, 2)
        rows.append(row)
    notes = [
        "worst case: per run, the minimum over the grid's points of its mean return there "
        "(RRLS's protocol), then the IQM and mean over runs; grid mean: per run, the mean over "
        "the points, then the IQM over runs. worst point: where most runs have their worst "
        "case. Episode length"
        + (" and forward distance" if has_distance else "")
        + " at worst: means over runs, each at its own worst point."
    ]
    if (grid["partial_runs"] > 0).any():
        notes.append("Some runs lack grid points (see the list of runs not used).")
    return Table(
        "grid",
        "Robustness grid: worst case and mean over the grid",
        _csv_frame(grid),
        pd.DataFrame(rows),
        tuple(notes),
    )


def improvement_table(improvement: pd.DataFrame) -> Table:
    """P(X > Y) for each pair of algorithms, per task and over all tasks."""
    rows = [
        {
            "X": r.x,
            "Y": r.y,
            "task": r.task,
            "P(X > Y) [95% CI]": interval(r.point, r.low, r.high, 2),
            "runs X / Y": f"{r.runs_x} / {r.runs_y}",
        }
        for r in improvement.itertuples()
    ]
    return Table(
        "improvement",
        "Probability of improvement: P(a run of X scores above a run of Y)",
        improvement,
        pd.DataFrame(rows, columns=["X", "Y", "task", "P(X > Y) [95% CI]", "runs X / Y"]),
    )


def runs_table(cells: pd.DataFrame) -> Table:
    """Every planned cell, its status and the MLflow run used."""
    display = cells[["name", "status", "run_id", "config_hash"]].astype(str)
    display = display.replace({"run_id": {"": EMPTY}})
    return Table("runs", "Planned runs and the MLflow runs used", cells, display)
