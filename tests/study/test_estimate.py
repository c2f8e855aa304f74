"""The cost estimate: scheduling, episode budgets as step ranges, and `plan --estimate`."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gppo.algorithms import Progress
from gppo.run_core import RunHooks, execute
from gppo.spec.plan import expand
from gppo.spec.study_spec import load_study
from gppo.study.estimate import (
    Throughput,
    calibrate,
    calibrate_together,
    calibration_key,
    episode_steps,
    estimate_cell,
    schedule_length,
    time_limit,
)

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

STUDY = """
name: est
seeds: 2
algorithms:
  - name: ppo
    overrides: {hidden: [8]}
  - name: ddpg
    overrides: {hidden: [8], start_steps: 100, update_after: 100}
environments:
  - id: InvertedPendulum-v5
    steps: 20000
  - id: Pendulum-v1
    episodes: 30
perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=0.5]
evaluation: {episodes: 4, every: 5000, periodic_episodes: 2, deterministic: true}
executor: {kind: local, workers: 2}
"""


def test_cells_are_scheduled_in_plan_order_on_the_first_free_worker() -> None:
    assert schedule_length([3, 3, 2, 2, 2], 2) == 7  # 3+2+2 | 3+2 (the best split is 6)
    assert schedule_length([5, 1, 1, 1], 2) == 5  # 5 | 1+1+1
    assert schedule_length([1, 1, 1, 5], 2) == 6  # the long cell starts late: 1+1 | 1+5
    assert schedule_length([4.0], 8) == 4.0
    assert schedule_length([1, 2, 3], 1) == 6
    assert schedule_length([], 2) == 0.0
    with pytest.raises(ValueError, match="workers"):
        schedule_length([1], 0)


def test_episode_budgets_span_the_calibrated_length_to_the_time_limit() -> None:
    speed = Throughput(1000.0, 4000.0, mean_episode_length=20.0, time_limit=1000)
    assert episode_steps(30, speed) == (600.0, 30_000.0)
    # A task whose calibration saw no episode end: the floor is one step per episode.
    blind = Throughput(1000.0, 4000.0, math.nan, 200)
    assert episode_steps(10, blind) == (10.0, 2000.0)
    assert time_limit("Pendulum-v1") == 200
    assert time_limit("Walker2d-v5") == 1000


def test_a_cell_costs_its_budget_and_every_evaluation(tmp_path: Path) -> None:
    (tmp_path / "study.yaml").write_text(STUDY)
    spec = load_study(tmp_path / "study.yaml")
    plan = expand(spec)
    ppo = next(r for r in plan.runs if r.algorithm == "ppo" and r.env_id.startswith("Inverted"))
    speed = Throughput(2000.0, 5000.0, mean_episode_length=50.0, time_limit=1000)
    cell = estimate_cell(ppo, speed)
    assert cell.train_s == (10.0, 10.0)  # 20,000 steps at 2,000/s, whatever the episodes
    # 2 variants x (4 final episodes + 4 periodic evaluations (every 5,000 of 20,000) x 2
    # periodic episodes) of 50..1000 steps at 5,000 steps/s.
    episodes = 2 * (4 + 4 * 2)
    assert cell.eval_s == pytest.approx((episodes * 50 / 5000, episodes * 1000 / 5000))
    ddpg = next(r for r in plan.runs if r.algorithm == "ddpg" and r.env_id == "Pendulum-v1")
    cell = estimate_cell(ddpg, Throughput(500.0, 5000.0, 200.0, 200))
    assert cell.train_s == (30 * 200 / 500, 30 * 200 / 500)
    # Seeds share a calibration; algorithms and envs do not.
    keys = {calibration_key(r) for r in plan.runs}
    assert len(keys) == 4


def test_the_evaluation_grid_adds_its_episodes_to_the_cells_it_covers(tmp_path: Path) -> None:
    grid = (
        "evaluate_grid: {gravity: [0.5, 1], mass: [1, 2], episodes: 3,"
        " environments: [InvertedPendulum-v5]}\n"
    )
    (tmp_path / "study.yaml").write_text(STUDY + grid)
    plan = expand(load_study(tmp_path / "study.yaml"))
    speed = Throughput(2000.0, 5000.0, mean_episode_length=50.0, time_limit=1000)
    covered = next(r for r in plan.runs if r.env_id == "InvertedPendulum-v5")
    assert covered.eval_grid == ("gravity=0.5", "gravity=0.5,mass=2", "nominal", "mass=2")
    # 24 episodes as above, plus 4 points x 3 episodes.
    episodes = 2 * (4 + 4 * 2) + 4 * 3
    cell = estimate_cell(covered, speed)
    assert cell.eval_s == pytest.approx((episodes * 50 / 5000, episodes * 1000 / 5000))
    uncovered = next(r for r in plan.runs if r.env_id == "Pendulum-v1")
    assert uncovered.eval_grid == ()
    # 30 episodes of 200 steps: one periodic evaluation; no grid episodes.
    pendulum = Throughput(500.0, 5000.0, mean_episode_length=200.0, time_limit=200)
    episodes = 2 * (4 + 1 * 2)
    assert estimate_cell(uncovered, pendulum).eval_s == pytest.approx((episodes * 200 / 5000,) * 2)


def test_plan_estimate_calibrates_and_prints_cost_per_cell_and_in_total(tmp_path: Path) -> None:
    study = tmp_path / "study.yaml"
    ddpg = "  - name: ddpg\n    overrides: {hidden: [8], start_steps: 100, update_after: 100}\n"
    study.write_text(STUDY.replace(ddpg, ""))
    done = subprocess.run(
        [sys.executable, "-m", "gppo.cli", "plan", str(study), "--estimate"],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.count("calibrated ppo on ") == 2  # one per env, shared by the two seeds
    assert "training env-steps/s" in done.stderr
    for name in ("ppo/InvertedPendulum-v5/nominal/seed=0", "ppo/Pendulum-v1/nominal/seed=1"):
        assert name in done.stdout
    assert "CPU-hours" in done.stdout
    assert "wall time on 2 worker(s)" in done.stdout
    # An episode budget is a range; a step budget is one number.
    pendulum_row = next(line for line in done.stdout.splitlines() if "ppo/Pendulum-v1" in line)
    assert "-" in pendulum_row.split("│")[3]
    assert not (tmp_path / "runs").exists()  # nothing of the study was started or written


#: How far a measured run's training may be from its estimate: the calibration is a 4,096-step
#: run of the same setup, so what differs is start-up and noise in the CPU time itself (measured
#: here: 1.12x). 1.5x either way still fails an estimate that counts the budget twice (tried).
TRAIN_FACTOR = 1.5
#: The same for training and evaluation together, against the estimate's range (the episode
#: lengths of a trained policy lie between the calibration's and the time limit).
TOTAL_FACTOR = 2.0


def test_the_estimate_is_within_a_stated_factor_of_a_measured_run(tmp_path: Path) -> None:
    """Calibrate a cell, then run it for real through the run core and compare CPU times
    (this thread's, as the calibration measures them: load on the machine does not enter)."""
    study = STUDY.replace("    steps: 20000", "    steps: 16384").replace(
        "evaluation: {episodes: 4, every: 5000, periodic_episodes: 2, deterministic: true}",
        "evaluation: {episodes: 8, every: 8192, periodic_episodes: 2, deterministic: true}",
    )
    (tmp_path / "study.yaml").write_text(study)
    plan = expand(load_study(tmp_path / "study.yaml"))
    cell = next(r for r in plan.runs if r.algorithm == "ppo" and r.env_id.startswith("Inverted"))
    estimated = estimate_cell(cell, calibrate(cell))
    last_report = [0.0]

    def progress(_: Progress, /) -> None:
        last_report[0] = time.thread_time()

    started = time.thread_time()
    output = execute(cell.run_plan(), RunHooks(progress=progress))
    total = time.thread_time() - started
    training = last_report[0] - started
    assert output.result.env_steps == 16384
    low, high = estimated.train_s
    assert low / TRAIN_FACTOR <= training <= high * TRAIN_FACTOR, (training, estimated)
    low, high = estimated.total_s
    assert low / TOTAL_FACTOR <= total <= high * TOTAL_FACTOR, (total, estimated)


def test_copies_calibrated_together_run_the_same_setup_each(tmp_path: Path) -> None:
    """Two copies at once, in their own processes: each trains the cell's setup with its seed
    (so the episodes they see are the ones one calibration sees) and the rates are theirs."""
    (tmp_path / "study.yaml").write_text(STUDY)
    plan = expand(load_study(tmp_path / "study.yaml"))
    cell = next(r for r in plan.runs if r.algorithm == "ppo" and r.env_id.startswith("Inverted"))
    alone = calibrate(cell, steps=1024)
    together = calibrate_together(cell, 2, steps=1024)
    assert together.mean_episode_length == alone.mean_episode_length
    assert together.time_limit == alone.time_limit == 1000
    assert math.isfinite(together.train_steps_per_s)
    assert together.train_steps_per_s > 0
    assert math.isfinite(together.eval_steps_per_s)
    assert together.eval_steps_per_s > 0
