"""The robustness grid's report side on hand-built frames: each run's worst case over the grid,
its aggregate over runs, the heatmaps' data, the grid table, figures and section; and the
sentence naming the policies that barely move."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_analysis_summary import SETTINGS, frames

from gppo.analysis import behaviour, figures, grid, stats, summary, tables, text
from gppo.analysis.frames import GRID_AXES, GRID_COLUMNS, StudyFrames
from gppo.analysis.report import ReportOptions, write_report
from gppo.analysis.scores import Task

WALKER = Task("Walker2d-v5", "nominal")


def point_string(scales: Mapping[str, float]) -> str:
    """The canonical string of a grid point: scale-1 axes dropped, ``nominal`` for none."""
    items = [f"{a}={s:g}" for a, s in scales.items() if s != 1.0]
    return ",".join(items) or "nominal"


def grid_rows(
    axes: Mapping[str, Sequence[float]],
    value: Callable[[str, int, dict[str, float]], float],
    algorithms: Sequence[str] = ("a",),
    seeds: int = 4,
    env: str = "Walker2d-v5",
) -> pd.DataFrame:
    """One row per algorithm x seed x grid point (itertools.product order over ``axes``), with
    ``return_mean = value(algorithm, seed, scales)``; length 1000 and distance 5 m except where
    a run has its minimum (length 100 + seed, distance 0.1 x seed)."""
    rows = []
    names = list(axes)
    for algorithm in algorithms:
        for seed in range(seeds):
            points = [dict(zip(names, c, strict=True)) for c in itertools.product(*axes.values())]
            returns = [value(algorithm, seed, p) for p in points]
            low = int(np.argmin(returns))
            for i, (scales, r) in enumerate(zip(points, returns, strict=True)):
                rows.append(
                    {
                        "algorithm": algorithm,
                        "env": env,
                        "train_perturbation": "nominal",
                        "seed": seed,
                        "run_id": f"{algorithm}{seed}",
                        "grid_point": point_string(scales),
                        **{a: float(scales.get(a, 1.0)) for a in GRID_AXES},
                        "return_mean": r,
                        "return_std": 1.0,
                        "length_mean": 100.0 + seed if i == low else 1000.0,
                        "distance_mean": 0.1 * seed if i == low else 5.0,
                    }
                )
    return pd.DataFrame(rows, columns=list(GRID_COLUMNS))


#: Four runs on a gravity x mass grid, each failing at its own point: (point, return) of the
#: low point; every other point returns 500, 600, 700, 800 for seeds 0..3.
LOWS = {
    0: ((0.5, 1.0), 100.0),
    1: ((2.0, 2.0), 200.0),
    2: ((0.5, 1.0), 50.0),
    3: ((2.0, 1.0), 400.0),
}
TWO_AXES = {"gravity": (0.5, 2.0), "mass": (1.0, 2.0)}


def _two_axes(algorithm: str, seed: int, scales: dict[str, float]) -> float:
    point, low = LOWS[seed]
    offset = 0.0 if algorithm == "a" else 1000.0
    here = (scales["gravity"], scales["mass"])
    return offset + (low if here == point else 500.0 + 100.0 * seed)


def with_grid(
    data: StudyFrames, rows: pd.DataFrame, axes: Sequence[str], episodes: int = 10
) -> StudyFrames:
    return StudyFrames(
        **{**data.__dict__, "grid": rows, "grid_axes": tuple(axes), "grid_episodes": episodes}
    )


def walker(algorithms: Sequence[str] = ("a",), seeds: int = 4) -> StudyFrames:
    return frames({(a, "Walker2d-v5"): [100.0 * (s + 1) for s in range(seeds)] for a in algorithms})


# ---------------------------------------------------------------------------------------------
# Each run's worst case and its aggregate over runs
# ---------------------------------------------------------------------------------------------

#: By hand: each run's minimum over its four points, and its mean over them.
WORST = [100.0, 200.0, 50.0, 400.0]
GRID_MEAN = [(100 + 3 * 500) / 4, (200 + 3 * 600) / 4, (50 + 3 * 700) / 4, (400 + 3 * 800) / 4]


def test_each_run_has_its_own_worst_case() -> None:
    runs = grid.run_summaries(grid_rows(TWO_AXES, _two_axes))
    assert list(runs["seed"]) == [0, 1, 2, 3]
    np.testing.assert_allclose(runs["worst"], WORST)
    np.testing.assert_allclose(runs["grid_mean"], GRID_MEAN)
    assert list(runs["worst_point"]) == [
        "gravity=0.5",
        "gravity=2,mass=2",
        "gravity=0.5",
        "gravity=2",
    ]
    assert list(runs["points"]) == [4, 4, 4, 4]
    np.testing.assert_allclose(runs["worst_length"], [100.0, 101.0, 102.0, 103.0])
    np.testing.assert_allclose(runs["worst_distance"], [0.0, 0.1, 0.2, 0.3])


def test_the_worst_case_over_runs_by_hand() -> None:
    data = with_grid(walker(("a", "b")), grid_rows(TWO_AXES, _two_axes, ("a", "b")), TWO_AXES)
    est = grid.grid_estimates(data, SETTINGS).set_index("algorithm")
    a = est.loc["a"]
    # Sorted worst cases 50, 100, 200, 400: the IQM of four cuts one from each end.
    assert a["worst_iqm"] == pytest.approx((100 + 200) / 2)
    assert a["worst_mean"] == pytest.approx(np.mean(WORST))
    ordered = sorted(GRID_MEAN)
    assert a["grid_mean_iqm"] == pytest.approx((ordered[1] + ordered[2]) / 2)
    assert a["grid_mean_mean"] == pytest.approx(np.mean(GRID_MEAN))
    assert a["worst_iqm_low"] <= a["worst_iqm"] <= a["worst_iqm_high"]
    assert a["worst_mean_low"] <= a["worst_mean"] <= a["worst_mean_high"]
    assert a["worst_iqm_low"] < a["worst_iqm_high"]
    assert (a["points"], a["runs"], a["partial_runs"]) == (4, 4, 0)
    assert (a["worst_point"], a["worst_point_runs"]) == ("gravity=0.5", 2)
    assert a["worst_length"] == pytest.approx(101.5)
    assert a["worst_distance"] == pytest.approx(0.15)
    assert est.loc["b", "worst_mean"] == pytest.approx(1000 + np.mean(WORST))
    assert a["task"] == WALKER


def test_the_worst_case_is_neither_a_maximum_nor_a_minimum_of_pooled_means() -> None:
    """The mutations the estimate must not be: each gives another number on these runs."""
    rows = grid_rows(TWO_AXES, _two_axes)
    worst = grid.run_summaries(rows)["worst"].to_numpy(float)
    per_run_max = rows.groupby("seed")["return_mean"].max().to_numpy(float)
    pooled_then_min = rows.groupby("grid_point")["return_mean"].mean().min()
    assert pooled_then_min == pytest.approx((100 + 600 + 50 + 800) / 4)
    assert not np.allclose(worst, per_run_max)
    assert not np.isclose(worst.mean(), pooled_then_min)
    assert not np.isclose(float(stats.iqm(worst)), pooled_then_min)


def test_the_cis_are_the_seeded_stratified_bootstrap_of_the_runs() -> None:
    """The CIs are rliable's over the runs' worst cases and grid means, from the report's
    Settings (reps, seed, confidence), as every other estimate's."""
    data = with_grid(walker(), grid_rows(TWO_AXES, _two_axes), TWO_AXES)
    row = grid.grid_estimates(data, SETTINGS).iloc[0]
    direct = stats.grouped_estimates(
        {
            ("a", WALKER, "worst"): np.array(WORST),
            ("a", WALKER, "grid_mean"): np.array(GRID_MEAN),
        },
        lambda s: np.stack([stats.iqm(s, 1), s.mean(axis=1)], axis=1),
        reps=SETTINGS.reps,
        seed=SETTINGS.seed,
        label="grid/a/",
        confidence=SETTINGS.confidence,
    )
    for quantity in ("worst", "grid_mean"):
        est = direct[("a", WALKER, quantity)]
        for i, name in enumerate(("iqm", "mean")):
            key = f"{quantity}_{name}"
            assert (row[key], row[f"{key}_low"], row[f"{key}_high"]) == (
                est.point[i],
                est.low[i],
                est.high[i],
            ), key
    assert min(WORST) <= row["worst_iqm_low"]
    assert row["worst_iqm_high"] <= max(WORST)
    assert grid.grid_estimates(data, SETTINGS).iloc[0].equals(row)  # seeded: the same digits


def test_ties_for_the_worst_point_go_to_the_first_in_grid_order() -> None:
    def value(_: str, seed: int, scales: dict[str, float]) -> float:
        low = {0: (2.0, 2.0), 1: (0.5, 2.0)}[seed]  # one run each: a tie
        return 0.0 if (scales["gravity"], scales["mass"]) == low else 10.0

    data = with_grid(walker(seeds=2), grid_rows(TWO_AXES, value, seeds=2), TWO_AXES)
    row = grid.grid_estimates(data, SETTINGS).iloc[0]
    assert (row["worst_point"], row["worst_point_runs"]) == ("gravity=0.5,mass=2", 1)
    flat = grid_rows({"gravity": (0.5, 2.0)}, lambda *_: 3.0, seeds=1)
    assert grid.run_summaries(flat)["worst_point"].iloc[0] == "gravity=0.5"


def test_a_run_short_of_points_is_counted() -> None:
    rows = grid_rows(TWO_AXES, _two_axes)
    rows = rows[~((rows["seed"] == 3) & (rows["grid_point"] == "gravity=2"))]
    data = with_grid(walker(), rows, TWO_AXES)
    row = grid.grid_estimates(data, SETTINGS).iloc[0]
    assert (row["points"], row["runs"], row["partial_runs"]) == (4, 4, 1)
    table = tables.grid_table(grid.grid_estimates(data, SETTINGS), 10)
    assert any("lack grid points" in n for n in table.notes)


# ---------------------------------------------------------------------------------------------
# The heatmaps' data
# ---------------------------------------------------------------------------------------------

THREE_AXES = {"gravity": (0.5, 1.0), "mass": (1.0, 2.0), "friction": (0.5, 2.0)}


def _three_axes(_: str, seed: int, s: dict[str, float]) -> float:
    return 100 * s["gravity"] + 10 * s["mass"] + 1000 * s["friction"] + 1e4 * seed


def test_the_heatmap_is_the_mean_over_runs_and_the_third_axis_by_hand() -> None:
    rows = grid_rows(THREE_AXES, _three_axes, seeds=2)
    pivot = grid.heatmap(rows, "a", WALKER, "gravity", "mass")
    assert list(pivot.index) == [1.0, 2.0]
    assert list(pivot.columns) == [0.5, 1.0]
    assert pivot.index.name == "mass"
    assert pivot.columns.name == "gravity"
    # Over seeds 0 and 1 (mean 5000) and friction 0.5 and 2 (mean 1250).
    expected = [[50 + 10 + 1250 + 5000, 100 + 10 + 1250 + 5000], [50 + 20 + 6250, 100 + 20 + 6250]]
    np.testing.assert_allclose(pivot.to_numpy(float), expected)
    other = grid.heatmap(rows, "a", WALKER, "mass", "friction")
    # gravity averaged: (50 + 100) / 2 = 75.
    np.testing.assert_allclose(
        other.to_numpy(float),
        [
            [75 + 10 + 500 + 5000, 75 + 20 + 500 + 5000],
            [75 + 10 + 2000 + 5000, 75 + 20 + 2000 + 5000],
        ],
    )
    # Dropping the average over the third axis (taking friction 0.5 only) gives other digits.
    first_only = rows[rows["friction"] == 0.5].groupby(["mass", "gravity"])["return_mean"].mean()
    assert not np.allclose(first_only.unstack("gravity").to_numpy(float), pivot.to_numpy(float))


def test_the_pairs_of_axes() -> None:
    assert grid.axis_pairs(("gravity", "mass", "friction")) == [
        ("gravity", "mass"),
        ("gravity", "friction"),
        ("mass", "friction"),
    ]
    assert grid.axis_pairs(("gravity", "friction")) == [("gravity", "friction")]
    assert grid.axis_pairs(("mass",)) == []


def test_a_heatmap_figure_per_task_and_a_line_for_one_axis() -> None:
    rows = grid_rows(THREE_AXES, _three_axes, ("a", "b"), seeds=2)
    colours = figures.palette(("a", "b"))
    fig = figures.grid_heatmaps(rows, WALKER, "Walker2d-v5", ("a", "b"), tuple(THREE_AXES), colours)
    assert fig is not None
    heat = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(heat) == 2 * 3  # algorithms x pairs of axes
    limits = {ax.collections[0].get_clim() for ax in heat}
    assert len(limits) == 1  # one colour scale for the figure
    assert len(heat[0].texts) == 4  # annotated: 2 x 2 scales
    line = figures.grid_heatmaps(
        grid_rows({"gravity": (0.5, 1.0, 2.0)}, lambda *_: 1.0, seeds=1),
        WALKER,
        "Walker2d-v5",
        ("a",),
        ("gravity",),
        colours,
    )
    assert line is not None
    assert len(line.axes[0].lines) == 2  # the algorithm's line and the nominal marker
    assert (
        figures.grid_heatmaps(rows, Task("Hopper-v5", "nominal"), "x", ("a",), ("mass",), colours)
        is None
    )
    assert figures.grid_figure_name("Walker2d-v5 / trained gravity=0.5") == (
        "grid_Walker2d-v5_trained_gravity_0.5"
    )


# ---------------------------------------------------------------------------------------------
# The table and the report
# ---------------------------------------------------------------------------------------------


def test_the_grid_table() -> None:
    data = with_grid(walker(("a", "b")), grid_rows(TWO_AXES, _two_axes, ("a", "b")), TWO_AXES)
    table = tables.grid_table(grid.grid_estimates(data, SETTINGS), 10)
    assert table.title == "Robustness grid: worst case and mean over the grid"
    assert list(table.display.columns) == [
        "algorithm",
        "task",
        "points",
        "episodes per point",
        "runs",
        "worst case IQM [95% CI]",
        "worst case mean [95% CI]",
        "grid mean IQM [95% CI]",
        "worst point",
        "episode length at worst",
        "forward distance at worst",
    ]
    a = table.display.iloc[0]
    assert a["worst case IQM [95% CI]"].startswith("150.0 [")
    assert a["worst case mean [95% CI]"].startswith("187.5 [")
    assert a["worst point"] == "gravity=0.5 (2/4 runs)"
    assert (a["points"], a["episodes per point"], a["runs"]) == ("4", "10", "4")
    assert "RRLS" in table.notes[0]
    assert {"env", "train_perturbation", "worst_iqm", "grid_mean_iqm"} <= set(table.data.columns)
    unknown = tables.grid_table(grid.grid_estimates(data, SETTINGS), 0)
    assert "episodes per point" not in unknown.display.columns
    only_a = with_grid(walker(("a", "b")), grid_rows(TWO_AXES, _two_axes, ("a",)), TWO_AXES)
    est = grid.grid_estimates(only_a, SETTINGS).set_index("algorithm")
    assert est.loc["b", "runs"] == 0
    assert math.isnan(est.loc["b", "worst_iqm"])
    shown = tables.grid_table(est.reset_index(), 10).display.set_index("algorithm").loc["b"]
    assert shown["worst case IQM [95% CI]"] == "no grid result"
    assert shown["worst point"] == tables.EMPTY


def _report(data: StudyFrames, out: Path) -> tuple[str, set[str]]:
    write_report(data, out, ReportOptions(settings=SETTINGS, compare="none"))
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    return (out / "report.md").read_text(), names


def test_a_report_with_a_grid_has_its_section_table_and_heatmaps(tmp_path: Path) -> None:
    rows = grid_rows(THREE_AXES, _three_axes, ("a", "b"))
    data = with_grid(walker(("a", "b")), rows, tuple(THREE_AXES), episodes=7)
    report, names = _report(data, tmp_path / "rep")
    assert "## Robustness grid" in report
    section = report.split("## Robustness grid", 1)[1].split("\n## ", 1)[0]
    assert "minimum over the grid's points of its mean return" in section
    assert "RRLS" in section
    assert "7 episodes per point" in section
    assert "8 points" in section
    assert "gravity x0.5, x1; mass x1, x2; friction x0.5, x2" in section
    assert "**Robustness grid: worst case and mean over the grid**" in section
    assert "](figures/grid_Walker2d-v5.png)" in section
    assert {f"tables/grid.{ext}" for ext in ("md", "tex", "csv")} <= names
    assert {"figures/grid_Walker2d-v5.png", "figures/grid_Walker2d-v5.pdf"} <= names
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "<h2>Robustness grid</h2>" in html
    csv = pd.read_csv(tmp_path / "rep" / "tables" / "grid.csv")
    assert list(csv["algorithm"]) == ["a", "b"]
    worst = grid.run_summaries(rows).groupby("algorithm")["worst"].mean()
    np.testing.assert_allclose(csv["worst_mean"], worst.to_numpy(float))
    _report(data, tmp_path / "again")
    for name in sorted(names):  # the same frames give the same bytes, figures included
        first = (tmp_path / "rep" / name).read_bytes()
        assert (tmp_path / "again" / name).read_bytes() == first, name


def test_a_report_without_a_grid_has_no_grid_section(tmp_path: Path) -> None:
    data = walker(("a", "b"))
    assert data.grid.empty
    assert data.grid_axes == ()
    report, names = _report(data, tmp_path / "rep")
    assert "Robustness grid" not in report
    assert not any("grid" in n for n in names)
    est = summary.estimate_all(data, SETTINGS, lambda _: None)
    assert est.grid.empty


def test_the_frames_refuse_a_bad_grid() -> None:
    data = walker()
    rows = grid_rows(TWO_AXES, _two_axes)
    with pytest.raises(ValueError, match="lacks the columns"):
        with_grid(data, rows.drop(columns=["friction"]), TWO_AXES)
    with pytest.raises(ValueError, match="in that order"):
        with_grid(data, rows, ("mass", "gravity"))
    with pytest.raises(ValueError, match="names no axis"):
        with_grid(data, rows, ())


# ---------------------------------------------------------------------------------------------
# Policies that barely move
# ---------------------------------------------------------------------------------------------


def test_the_policies_that_barely_move_by_hand() -> None:
    """Hopper-v5 seed s walks s + 1 m on nominal dynamics and half that under gravity=0.5
    (tests/analysis/test_analysis_summary.py's frames); Pendulum-v1 reports no distance."""
    data = frames(
        {("a", "Hopper-v5"): [1.0, 2.0], ("b", "Hopper-v5"): [3.0], ("a", "Pendulum-v1"): [1.0]},
        evaluate=("nominal", "gravity=0.5"),
    )
    still = behaviour.barely_moving(data)
    # a: nominal (1 + 2) / 2 = 1.5 m moves, gravity=0.5 0.75 m does not; b: 1 m and 0.5 m.
    assert list(zip(still["algorithm"], still["eval_perturbation"], strict=True)) == [
        ("a", "gravity=0.5"),
        ("b", "gravity=0.5"),
    ]
    np.testing.assert_allclose(still["distance"], [0.75, 0.5])
    assert set(still["label"]) == {"Hopper-v5"}  # Pendulum-v1's NaN distance is skipped
    assert list(still["runs"]) == [2, 1]
    assert len(behaviour.barely_moving(data, threshold=1.01)) == 3  # b's nominal 1 m too
    robust = summary.robustness_estimates(data, SETTINGS).set_index(
        ["algorithm", "label", "eval_perturbation"]
    )
    for r in still.itertuples():  # the numbers the robustness table shows
        assert robust.loc[(r.algorithm, r.label, r.eval_perturbation), "distance"] == pytest.approx(
            r.distance
        )
    sentence = text.standing_still(data)
    assert sentence.startswith("These policies barely move (mean forward distance under 1 m): ")
    assert "a on Hopper-v5 (gravity=0.5: 0.75 m), b on Hopper-v5 (gravity=0.5: 0.50 m)" in sentence


def test_the_text_says_when_every_policy_moves_or_no_task_measures_distance() -> None:
    moving = frames({("a", "Hopper-v5"): [1.0, 2.0, 3.0]})  # 1, 2, 3 m
    assert behaviour.barely_moving(moving).empty
    assert text.standing_still(moving).startswith("Every policy moves: no mean forward distance")
    pendulum = frames({("a", "Pendulum-v1"): [1.0, 2.0]})
    assert not behaviour.measures_distance(pendulum)
    assert text.standing_still(pendulum) == ""
    assert math.isnan(pendulum.final["distance_mean"].iloc[0])


def test_the_runs_that_barely_move_are_named_one_by_one() -> None:
    """A cell's mean distance can hide a run that stands: a's seeds walk 0.2 m and 2 m on
    nominal (mean 1.1 m, so the cell moves), and the text names seed 0 anyway."""
    data = frames({("a", "Hopper-v5"): [1.0, 2.0], ("b", "Hopper-v5"): [3.0]})
    final = data.final.copy()
    stands = (final["algorithm"] == "a") & (final["seed"] == 0)
    final.loc[stands, "distance_mean"] = 0.2
    data = dataclasses.replace(data, final=final)
    assert behaviour.barely_moving(data).empty  # a: 1.1 m, b: 1 m on average
    runs = behaviour.still_runs(data, "nominal")
    assert list(zip(runs["algorithm"], runs["seed"], runs["of"], strict=True)) == [("a", 0, 2)]
    row = final[stands].iloc[0]
    assert runs["return_mean"].iloc[0] == row["return_mean"]
    assert runs["length_mean"].iloc[0] == row["length_mean"]
    # A higher threshold takes b's only run (1 m) and a's other one (2 m) stays out.
    wider = behaviour.still_runs(data, "nominal", threshold=1.5)
    assert list(zip(wider["algorithm"], wider["seed"], wider["of"], strict=True)) == [
        ("a", 0, 2),
        ("b", 0, 1),
    ]
    sentence = text.standing_still(data)
    assert sentence.startswith("Every cell's policies move on average")
    assert (
        "Run by run on `nominal`, these barely move (under 1 m): a on Hopper-v5, 1 of 2 runs: "
        f"seed 0 (return {row['return_mean']:.0f}, {row['length_mean']:.0f} steps an episode, "
        "0.20 m)."
    ) in sentence
