"""The report's figures, drawn from the estimate frames of :mod:`gppo.analysis.summary`.

Figures are built on :class:`matplotlib.figure.Figure` objects, never through ``pyplot``: no
GUI backend is touched, no global figure state is kept, and the Agg renderer writes the PNG.
Seaborn supplies the style and the colour-blind palette. Every file is written with fixed
metadata (no creation date), so the same estimates give the same bytes.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gppo.analysis.frames import GPPO_UNCERTAINTY, TRAIN_RETURN
from gppo.analysis.grid import axis_means, axis_pairs, heatmap
from gppo.analysis.scores import Task

#: Raster resolution of the PNGs.
DPI = 110
#: Panels per row in the grids of per-task panels.
COLUMNS = 4
#: Metadata that keeps the files byte-identical from run to run.
_METADATA: dict[str, dict[str, Any]] = {
    "png": {"Software": None},
    "pdf": {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None},
}


@dataclass(frozen=True)
class FigureFile:
    """A figure written as ``figures/<name>.png`` and ``.pdf``."""

    name: str
    title: str
    caption: str


def palette(algorithms: Sequence[str]) -> dict[str, Any]:
    """One colour per algorithm, in the study's order, the same in every figure."""
    colours = sns.color_palette("colorblind", max(len(algorithms), 1))
    return dict(zip(algorithms, colours, strict=False))


def _grid(panels: int, width: float = 4.0, height: float = 3.0) -> tuple[Figure, list[Axes]]:
    cols = min(COLUMNS, max(panels, 1))
    rows = math.ceil(max(panels, 1) / cols)
    with sns.axes_style("whitegrid"):
        fig = Figure(figsize=(width * cols, height * rows), layout="constrained")
        axes = fig.subplots(rows, cols, squeeze=False).reshape(-1)
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig, list(axes[:panels])


def save(fig: Figure, folder: Path, name: str) -> None:
    """Write ``folder/name.png`` and ``folder/name.pdf``."""
    for ext in ("png", "pdf"):
        fig.savefig(folder / f"{name}.{ext}", dpi=DPI, metadata=_METADATA[ext])


def _legend(fig: Figure, axes: Sequence[Axes], order: Sequence[str] = ()) -> None:
    """One legend for the whole figure, below the panels: every panel's entries once, those
    named in ``order`` first and in that order."""
    found: dict[str, Any] = {}
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        for handle, text in zip(handles, labels, strict=True):
            found.setdefault(text, handle)
    entries = {k: found[k] for k in order if k in found} | found
    if entries:
        fig.legend(
            list(entries.values()),
            list(entries),
            loc="outside lower center",
            ncols=min(len(entries), 4),
            fontsize="small",
        )


def _band(
    ax: Axes, x: Any, frame: pd.DataFrame, colour: Any, name: str | None, **style: Any
) -> None:
    ax.plot(x, frame["point"], color=colour, label=name, **style)
    ax.fill_between(x, frame["low"], frame["high"], color=colour, alpha=0.2, linewidth=0)


#: ``draw(ax, rows, colour, algorithm)``: one algorithm's rows of a panel drawn on it.
Draw = Callable[[Axes, pd.DataFrame, Any, str], None]
#: ``finish(ax, task, rows)``: what a task's panel adds after its algorithms' rows (lines, axis
#: labels).
Finish = Callable[[Axes, str, pd.DataFrame], None]


def _task_panels(rows: pd.DataFrame, colours: dict[str, Any], draw: Draw, finish: Finish) -> Figure:
    """A panel per task label of ``rows`` (in their order), titled with it: each algorithm's
    rows of the task drawn by ``draw`` in its colour, then ``finish``; one legend below, the
    algorithms in the order of ``colours``."""
    labels = list(dict.fromkeys(rows["label"]))
    fig, axes = _grid(len(labels))
    for ax, task in zip(axes, labels, strict=True):
        mine = rows[rows["label"] == task]
        for algorithm, group in mine.groupby("algorithm", sort=False):
            draw(ax, group, colours[str(algorithm)], str(algorithm))
        finish(ax, task, mine)
        ax.set_title(task, fontsize="medium")
    _legend(fig, axes, list(colours))
    return fig


def learning_curves(
    curves: pd.DataFrame,
    colours: dict[str, Any],
    published: Mapping[str, Mapping[str, float]] | None = None,
) -> Figure | None:
    """IQM training return over seeds against env steps or episodes, one panel per task; with
    ``published`` (per task label, per algorithm, a paper's final value) each of those values
    as a labelled horizontal line: a level to read the curves against, not a point on their
    axis (a paper's budget is its own)."""
    returns = curves[curves["metric"] == TRAIN_RETURN]
    if returns.empty:
        return None

    def draw(ax: Axes, group: pd.DataFrame, colour: Any, algorithm: str) -> None:
        _band(ax, group["x"], group, colour, algorithm)

    def finish(ax: Axes, task: str, mine: pd.DataFrame) -> None:
        for i, (algorithm, value) in enumerate((published or {}).get(task, {}).items()):
            style = ("--", ":")[i % 2]
            ax.axhline(value, color="black", linestyle=style, linewidth=1.0)
            ax.annotate(
                f"paper's final {algorithm.upper()}",
                (0.01, value),
                xycoords=("axes fraction", "data"),
                fontsize="x-small",
                va="bottom",
            )
        ax.set_xlabel(str(mine["axis"].iloc[0]))
        ax.set_ylabel("training return (IQM)")

    return _task_panels(returns, colours, draw, finish)


def interval_estimates(aggregate: pd.DataFrame, colours: dict[str, Any]) -> Figure | None:
    """Each aggregate metric with its CI, one panel per metric (rliable's layout)."""
    if aggregate.empty:
        return None
    names = {"median": "Median", "iqm": "IQM", "mean": "Mean", "og": "Optimality gap"}
    metrics = list(dict.fromkeys(aggregate["metric"]))
    algorithms = list(dict.fromkeys(aggregate["algorithm"]))
    fig, axes = _grid(len(metrics), width=3.0, height=0.5 + 0.45 * len(algorithms))
    for ax, metric in zip(axes, metrics, strict=True):
        mine = aggregate[aggregate["metric"] == metric].set_index("algorithm")
        for y, algorithm in enumerate(algorithms):
            row = mine.loc[algorithm]
            ax.barh(
                y,
                row["high"] - row["low"],
                left=row["low"],
                height=0.6,
                color=colours[algorithm],
                alpha=0.75,
            )
            ax.vlines(row["point"], y - 0.3, y + 0.3, color="black", linewidth=1.5)
        ax.set_yticks(
            range(len(algorithms)), algorithms if metric == metrics[0] else [""] * len(algorithms)
        )
        ax.set_title(names.get(metric, metric))
        ax.invert_yaxis()  # the study's first algorithm on top
        ax.set_xlabel("normalised score")
    return fig


def performance_profiles(profiles: pd.DataFrame, colours: dict[str, Any]) -> Figure | None:
    """Share of runs scoring above each threshold, with CI bands."""
    if profiles.empty:
        return None
    fig, (ax,) = _grid(1, width=5.0, height=3.5)
    for algorithm, group in profiles.groupby("algorithm", sort=False):
        _band(ax, group["tau"], group, colours[str(algorithm)], str(algorithm))
    ax.set_xlabel(r"normalised score $\tau$")
    ax.set_ylabel(r"fraction of runs with score $> \tau$")
    ax.legend(fontsize="small")
    return fig


def improvement(improvements: pd.DataFrame) -> Figure | None:
    """P(X > Y) over all tasks for each pair, with its CI."""
    overall = improvements[improvements["task"] == "all tasks"]
    if overall.empty:
        return None
    fig, (ax,) = _grid(1, width=5.0, height=0.8 + 0.5 * len(overall))
    pairs = [f"{r.x} > {r.y}" for r in overall.itertuples()]
    ys = np.arange(len(pairs))
    ax.barh(ys, overall["high"] - overall["low"], left=overall["low"], height=0.6, alpha=0.6)
    ax.vlines(overall["point"], ys - 0.3, ys + 0.3, color="black", linewidth=1.5)
    ax.axvline(0.5, color="grey", linestyle="--", linewidth=1)
    ax.set_yticks(ys, pairs)
    ax.invert_yaxis()  # the first pair on top
    ax.set_xlim(0, 1)
    ax.set_xlabel("P(X > Y)")
    return fig


def robustness(robust: pd.DataFrame, colours: dict[str, Any]) -> Figure | None:
    """Final return against the gravity scale, one panel per task (pure gravity changes only)."""
    rows = robust[np.isfinite(robust["gravity_scale"].to_numpy(float)) & (robust["runs"] > 0)]
    if rows["gravity_scale"].nunique() < 2:
        return None

    def draw(ax: Axes, group: pd.DataFrame, colour: Any, algorithm: str) -> None:
        group = group.sort_values("gravity_scale")
        _band(
            ax,
            group["gravity_scale"],
            group.rename(columns={"iqm": "point"}),
            colour,
            algorithm,
            marker="o",
        )

    def finish(ax: Axes, task: str, mine: pd.DataFrame) -> None:
        ax.axvline(1.0, color="grey", linestyle=":", linewidth=1)
        ax.set_xlabel("gravity scale (1 = nominal)")
        ax.set_ylabel("final return (IQM)")

    return _task_panels(rows, colours, draw, finish)


def gppo_uncertainty(curves: pd.DataFrame) -> Figure | None:
    """GPPO's predictive std of policy and value, and its value calibration, over training."""
    mine = curves[curves["metric"].isin(GPPO_UNCERTAINTY)]
    if mine.empty:
        return None
    labels = list(dict.fromkeys(mine["label"]))
    colours = dict(zip(labels, sns.color_palette("dark", len(labels)), strict=False))
    fig, axes = _grid(3, width=4.5, height=3.2 + 0.3 * math.ceil(len(labels) / 4))
    panels: Sequence[tuple[Axes, Sequence[str], str]] = (
        (axes[0], GPPO_UNCERTAINTY[:1], "policy predictive std"),
        (axes[1], GPPO_UNCERTAINTY[1:2], "value predictive std (return units)"),
        (axes[2], GPPO_UNCERTAINTY[2:], "share of value targets inside the interval"),
    )
    styles = {GPPO_UNCERTAINTY[2]: "-", GPPO_UNCERTAINTY[3]: "--"}
    for ax, metrics, ylabel in panels:
        for metric in metrics:
            for task, group in mine[mine["metric"] == metric].groupby("label", sort=False):
                name = str(task) if metric != GPPO_UNCERTAINTY[3] else None
                style = styles.get(metric, "-")
                _band(ax, group["x"], group, colours[str(task)], name, linestyle=style)
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel)
    axes[2].set_title("solid: 50% interval, dashed: 90%", fontsize="small")
    _legend(fig, axes)
    for level in (0.5, 0.9):
        axes[2].axhline(level, color="grey", linestyle=":", linewidth=1)
    return fig


def grid_figure_name(task_label: str) -> str:
    """The file stem of a task's grid figure: ``grid_Walker2d-v5``,
    ``grid_Walker2d-v5_trained_gravity_0.5``."""
    return "grid_" + re.sub(r"[^A-Za-z0-9.\-]+", "_", task_label).strip("_")


def _scale(value: float) -> str:
    return f"{value:g}"


def grid_heatmaps(
    grid: pd.DataFrame,
    task: Task,
    task_label: str,
    algorithms: Sequence[str],
    axes: Sequence[str],
    colours: dict[str, Any],
) -> Figure | None:
    """One task's robustness grid: a heatmap per algorithm (rows) and pair of axes (columns)
    of the mean return over runs and over the third axis (:func:`gppo.analysis.grid.heatmap`),
    annotated, on one colour scale; for a grid of one axis, the mean return against its scale,
    a line per algorithm. None when no algorithm has grid results on the task."""
    if not axes:
        return None
    present = [a for a in algorithms if not axis_means(grid, a, task, axes[:1]).empty]
    if not present:
        return None
    pairs = axis_pairs(axes)
    if not pairs:
        (axis,) = axes
        fig, (ax,) = _grid(1, width=5.0, height=3.5)
        for algorithm in present:
            means = axis_means(grid, algorithm, task, (axis,))
            ax.plot(
                means.index.to_numpy(float),
                means.to_numpy(float),
                marker="o",
                color=colours[algorithm],
                label=algorithm,
            )
        ax.axvline(1.0, color="grey", linestyle=":", linewidth=1)
        ax.set_title(task_label, fontsize="medium")
        ax.set_xlabel(f"{axis} scale (1 = nominal)")
        ax.set_ylabel("mean return over runs")
        ax.legend(fontsize="small")
        return fig
    maps = {(a, pair): heatmap(grid, a, task, *pair) for a in present for pair in pairs}
    values = np.concatenate([m.to_numpy(float).reshape(-1) for m in maps.values()])
    finite = values[np.isfinite(values)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    fig = Figure(figsize=(0.8 + 3.2 * len(pairs), 0.6 + 2.6 * len(present)), layout="constrained")
    panels = fig.subplots(len(present), len(pairs), squeeze=False)
    for i, algorithm in enumerate(present):
        for j, (x, y) in enumerate(pairs):
            ax = panels[i, j]
            data = maps[(algorithm, (x, y))].iloc[::-1]  # the largest y scale on top
            data.index = [_scale(v) for v in data.index]
            data.columns = [_scale(v) for v in data.columns]
            sns.heatmap(
                data,
                ax=ax,
                vmin=vmin,
                vmax=vmax,
                cmap="viridis",
                annot=True,
                fmt=".0f",
                annot_kws={"fontsize": "small"},
                cbar=False,
            )
            ax.tick_params(axis="y", rotation=0)
            ax.set_xlabel(f"{x} scale")
            ax.set_ylabel(f"{algorithm}\n{y} scale" if j == 0 else f"{y} scale")
            if i == 0:
                rest = [a for a in axes if a not in (x, y)]
                ax.set_title(
                    f"{x} x {y}" + (f" (mean over {rest[0]})" if rest else ""),
                    fontsize="medium",
                )
    fig.colorbar(panels[0, 0].collections[0], ax=panels.reshape(-1).tolist(), label="mean return")
    fig.suptitle(task_label, fontsize="medium")
    return fig
