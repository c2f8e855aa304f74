"""Reading a study's runs from MLflow into tidy frames (gppo.tracking.results), on real sqlite
stores.

The stores are built by ``tests/synthetic_study.py`` (a synthetic finished study).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from synthetic_study import GRID, grid_return, write_study_file, write_synthetic_study

from gppo.analysis.frames import GPPO_UNCERTAINTY, GRID_AXES, GRID_COLUMNS, TRAIN_RETURN
from gppo.envs.perturbations import SCALE_AXES, gravity_scale
from gppo.spec.plan import expand
from gppo.spec.study_spec import load_study
from gppo.tracking.report_provenance import study_hash
from gppo.tracking.results import load_results, resolve_store


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 algorithms x 1 env x 3 seeds, every cell FINISHED."""
    return write_synthetic_study(tmp_path_factory.mktemp("synthetic"))


def test_every_finished_cell_is_read(synthetic: Path) -> None:
    spec = load_study(synthetic)
    plan = expand(spec)
    frames = load_results(spec, plan)
    assert list(frames.cells["name"]) == [r.name for r in plan.runs]
    assert set(frames.cells["status"]) == {"FINISHED"}
    assert len(frames.final) == 6 * 3  # cells x eval perturbations
    assert len(frames.episodes) == 6 * 3 * 10
    returns = frames.curves[frames.curves["metric"] == TRAIN_RETURN]
    assert len(returns) == 6 * 40
    first = returns[returns["seed"] == 0].groupby("algorithm")["episode"].agg(["min", "max"])
    assert first.to_dict("list") == {"min": [1, 1], "max": [40, 40]}
    gppo_keys = set(frames.curves[frames.curves["algorithm"] == "gppo"]["metric"])
    assert gppo_keys == {TRAIN_RETURN, *GPPO_UNCERTAINTY}
    assert set(frames.curves[frames.curves["algorithm"] == "ppo"]["metric"]) == {TRAIN_RETURN}
    assert frames.problems == ()
    assert frames.provenance["study_hash"] == study_hash(plan)
    assert len(frames.provenance["runs"]) == 6


def test_final_means_match_the_per_episode_returns(synthetic: Path) -> None:
    spec = load_study(synthetic)
    frames = load_results(spec, expand(spec))
    pooled = frames.episodes.groupby(["algorithm", "seed", "eval_perturbation"])["return"]
    merged = frames.final.set_index(["algorithm", "seed", "eval_perturbation"]).join(
        pooled.agg(["mean", "std"]).rename(columns={"std": "sample_std"})
    )
    np.testing.assert_allclose(merged["return_mean"], merged["mean"], rtol=1e-12)
    # return_std is the population std over a cell's episodes (ddof 0, as the engine's
    # evaluation computes it), not pandas' sample std: with n episodes the two differ by
    # sqrt((n - 1) / n).
    n = pooled.count().reindex(merged.index)
    population_std = merged["sample_std"] * np.sqrt((n - 1) / n)
    np.testing.assert_allclose(merged["return_std"], population_std, rtol=1e-12)
    by_hand = pooled.apply(lambda r: float(np.sqrt(np.mean((r - r.mean()) ** 2))))
    np.testing.assert_allclose(merged["return_std"], by_hand.reindex(merged.index), rtol=1e-12)
    assert (merged["return_std"] > 0).all()


def test_runs_of_an_older_config_and_unfinished_attempts_are_not_used(tmp_path: Path) -> None:
    """The plan's hashes select the runs: a changed config reads as missing, not as the old run."""
    path = write_synthetic_study(
        tmp_path, algorithms=("ppo",), seeds=2, fail={"ppo/InvertedPendulum-v5/nominal/seed=1"}
    )
    spec = load_study(path)
    frames = load_results(spec, expand(spec))
    assert list(frames.cells["status"]) == ["FINISHED", "FAILED"]
    assert frames.cells["run_id"].iloc[1] == ""
    assert set(frames.final["seed"]) == {0}
    path.write_text(path.read_text().replace("episodes: 10", "episodes: 11"))
    changed = load_study(path)
    frames = load_results(changed, expand(changed))
    assert list(frames.cells["status"]) == ["missing", "missing"]
    assert frames.final.empty
    assert frames.curves.empty


def test_a_missing_store_is_read_as_empty_and_not_created(tmp_path: Path) -> None:
    spec = load_study(write_study_file(tmp_path))
    frames = load_results(spec, expand(spec))
    assert set(frames.cells["status"]) == {"missing"}
    assert not (tmp_path / "out").exists()


def test_a_copied_study_folder_reads_offline(synthetic: Path, tmp_path: Path) -> None:
    """The sqlite store and its artifacts travel together: the copy gives the same frames."""
    spec = load_study(synthetic)
    plan = expand(spec)
    original = load_results(spec, plan)
    copy = tmp_path / "copied"
    shutil.copytree(synthetic.parent / "out", copy)
    moved = synthetic.parent / "out-moved"
    (synthetic.parent / "out").rename(moved)  # the old absolute artifact paths are gone
    try:
        frames = load_results(spec, plan, resolve_store(spec, str(copy)))
    finally:
        moved.rename(synthetic.parent / "out")
    assert frames.problems == ()
    assert frames.episodes.equals(original.episodes)
    assert frames.final.equals(original.final)


@pytest.mark.parametrize(
    ("env", "text", "expected"),
    [
        ("Walker2d-v5", "nominal", 1.0),
        ("Walker2d-v5", "gravity=0.5", 0.5),
        ("Walker2d-v5", "gravity=moon", 1.62 / 9.81),
        ("Pendulum-v1", "gravity=moon", 1.62 / 10.0),
        ("Walker2d-v5", "gravity=[0,0,-19.62]", 2.0),
        ("Walker2d-v5", "gravity=[1,0,-9.81]", math.nan),
        ("Walker2d-v5", "mass=1.2", math.nan),
        ("Walker2d-v5", "gravity=0.5,mass=1.2", math.nan),
    ],
)
def test_gravity_scale(env: str, text: str, expected: float) -> None:
    np.testing.assert_allclose(gravity_scale(env, text), expected)


def test_resolve_store(synthetic: Path, tmp_path: Path) -> None:
    spec = load_study(synthetic)
    assert resolve_store(spec, None) == spec.tracking_uri
    folder = resolve_store(spec, str(synthetic.parent / "out"))
    assert folder == spec.tracking_uri
    assert resolve_store(spec, "http://127.0.0.1:5000") == "http://127.0.0.1:5000"
    with pytest.raises(ValueError, match="no MLflow sqlite store"):
        resolve_store(spec, str(tmp_path / "nowhere"))


def test_the_synthetic_store_holds_one_finished_run_per_cell(tmp_path: Path) -> None:
    """A dozen runs, each read back as its cell's one FINISHED run (how long building takes is
    not a test's business: benchmarks/report_speed.py builds larger stores)."""
    path = write_synthetic_study(tmp_path, seeds=6)
    spec = load_study(path)
    frames = load_results(spec, expand(spec))
    assert len(frames.cells) == 12
    assert set(frames.cells["status"]) == {"FINISHED"}
    assert frames.cells["run_id"].str.len().gt(0).all()
    assert frames.problems == ()


#: The grid's points in grid order (gravity outer), with their gravity, mass, friction scales.
SCALES = {
    "gravity=0.5": (0.5, 1.0, 1.0),
    "gravity=0.5,friction=2": (0.5, 1.0, 2.0),
    "nominal": (1.0, 1.0, 1.0),
    "friction=2": (1.0, 1.0, 2.0),
    "gravity=2": (2.0, 1.0, 1.0),
    "gravity=2,friction=2": (2.0, 1.0, 2.0),
}


def test_the_grid_metrics_of_every_finished_cell_are_read(tmp_path: Path) -> None:
    """Each FINISHED cell of a grid environment gives one row per grid point, in grid order,
    with the point's scales and the metrics it logged; a cell of another environment none; a
    cell that logged no grid metrics a problem per point."""
    lacking = "ppo/Walker2d-v5/nominal/seed=1"
    path = write_synthetic_study(
        tmp_path,
        envs=("InvertedPendulum-v5", "Walker2d-v5"),
        seeds=2,
        grid=GRID,
        no_grid={lacking},
        fail={"gppo/Walker2d-v5/nominal/seed=0"},
    )
    spec = load_study(path)
    plan = expand(spec)
    frames = load_results(spec, plan)
    assert frames.grid_axes == ("gravity", "friction")
    assert frames.grid_episodes == 4
    assert list(frames.grid.columns) == list(GRID_COLUMNS)
    points = list(SCALES)
    assert set(frames.grid["env"]) == {"Walker2d-v5"}
    read = frames.grid.groupby(["algorithm", "seed"], sort=False)["grid_point"].agg(list)
    assert read.to_dict() == {("gppo", 1): points, ("ppo", 0): points}
    runs = {r.name: r for r in plan.runs}
    for row in frames.grid.itertuples():
        run = runs[f"{row.algorithm}/{row.env}/nominal/seed={row.seed}"]
        assert row.return_mean == grid_return(run, row.grid_point)
        assert row.return_std == 5.0
        assert row.length_mean == 200.0 + run.eval_grid.index(row.grid_point)
        assert row.distance_mean == pytest.approx(0.5 + 0.1 * run.eval_grid.index(row.grid_point))
        assert row.run_id == frames.cells.set_index("name").loc[run.name, "run_id"]
        assert (row.gravity, row.mass, row.friction) == SCALES[row.grid_point]
    missing = [p for p in frames.problems if lacking in p]
    assert len(missing) == len(points)
    assert "has no metric grid/gravity:0.5 friction:2/return_mean" in "\n".join(missing)
    assert len(frames.problems) == len(points)  # nothing else is missing


def test_a_study_without_a_grid_reads_no_grid(synthetic: Path) -> None:
    spec = load_study(synthetic)
    frames = load_results(spec, expand(spec))
    assert frames.grid.empty
    assert list(frames.grid.columns) == list(GRID_COLUMNS)
    assert (frames.grid_axes, frames.grid_episodes) == ((), 0)


def test_the_analysis_names_the_axes_the_engine_scales() -> None:
    """gppo.analysis may not import the engine, so it keeps its own copy of the axes."""
    assert GRID_AXES == SCALE_AXES
