"""What a study will cost before it runs: CPU-hours per cell and wall time on its executor.

The estimate rests on throughput measured on this machine: a short calibration run of every
distinct (algorithm, config, env, parallel envs) in the plan, with the study's own settings and
one torch thread, as a worker runs it. From it:

- a cell's **training time** is its budget over the measured env-steps/s. A budget in episodes
  becomes a range of env steps: at least ``episodes x`` the mean episode length seen during the
  calibration (an early policy falls fast, so this is a floor), at most ``episodes x`` the task's
  time limit (every episode runs to the end). Both ends are printed;
- its **evaluation time** is the evaluation episodes (final, once per action mode, and, if
  ``evaluation.every`` is set, periodic ones, on each evaluation variant; plus the evaluation
  grid's on each point) x
  the same episode-length range, over the measured evaluation env-steps/s;
- the **wall time** schedules the cells in plan order, each on the first free worker, as the
  executors do, on the executor's workers (the local
  executor's ``workers``, or ``--workers``); a Ray cluster's size is unknown here, so without
  ``--workers`` only the longest cell (a floor on the wall time) is given.

Workers that train side by side share the memory bandwidth and the caches, so each setup is
calibrated by as many copies at once as the executor runs workers (at most one per core):
cells are costed at the speed they have beside one another. What it cannot know: which cells
will actually run beside which (a GPPO cell beside a PPO one runs faster than beside another
GPPO one), time-sharing when there are more workers than cores, and how learning changes the
cost per step (DDPG's random start steps are cheaper; longer episodes cost the same per step).
"""

from __future__ import annotations

import heapq
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
from rich.table import Table
from rich.text import Text

from gppo import arithmetic
from gppo.algorithms import Budget
from gppo.algorithms.progress import Progress
from gppo.algorithms.registry import train_config
from gppo.evaluation import evaluate
from gppo.spec.plan import Plan, RunSpec, canonical_json
from gppo.study.workers import worker_context

#: Env steps of a calibration run, at least (GPPO's and PPO's default rollouts are 2,288 and
#: 2,048 steps: two iterations fit, so an update is always measured).
CALIBRATION_STEPS = 4_096


@dataclass(frozen=True)
class Throughput:
    """Measured speed of one (algorithm, config, env) on this machine.

    Attributes:
        train_steps_per_s: env steps per second of training (rollouts and updates together).
        eval_steps_per_s: env steps per second of a deterministic evaluation.
        mean_episode_length: over the episodes the calibration's training finished (NaN if none).
        time_limit: the task's episode cap (its TimeLimit), or None.
    """

    train_steps_per_s: float
    eval_steps_per_s: float
    mean_episode_length: float
    time_limit: int | None


@dataclass(frozen=True)
class CellEstimate:
    """One cell's expected cost, as a (low, high) range in seconds of one worker."""

    run: RunSpec
    train_s: tuple[float, float]
    eval_s: tuple[float, float]

    @property
    def total_s(self) -> tuple[float, float]:
        return self.train_s[0] + self.eval_s[0], self.train_s[1] + self.eval_s[1]


@dataclass(frozen=True)
class StudyEstimate:
    """The whole study: every cell, CPU-hours, and the wall time on ``workers`` (or None)."""

    cells: tuple[CellEstimate, ...]
    workers: int | None

    @property
    def cpu_hours(self) -> tuple[float, float]:
        return (
            sum(c.total_s[0] for c in self.cells) / 3600,
            sum(c.total_s[1] for c in self.cells) / 3600,
        )

    @property
    def wall_s(self) -> tuple[float, float] | None:
        if self.workers is None:
            return None
        return (
            schedule_length([c.total_s[0] for c in self.cells], self.workers),
            schedule_length([c.total_s[1] for c in self.cells], self.workers),
        )

    @property
    def longest_cell_s(self) -> tuple[float, float]:
        return max(c.total_s[0] for c in self.cells), max(c.total_s[1] for c in self.cells)


def schedule_length(durations: Sequence[float], workers: int) -> float:
    """Makespan of ``durations`` started in order, each on the first worker to come free.

    That is how the executors run a plan (cells in plan order, a new one whenever a worker
    finishes), so a long cell late in the plan lengthens the study by its whole duration.
    """
    if workers <= 0:
        raise ValueError(f"workers must be positive, got {workers}")
    loads = [0.0] * min(workers, max(len(durations), 1))
    heapq.heapify(loads)
    for d in durations:
        heapq.heappush(loads, heapq.heappop(loads) + d)
    return max(loads)


def calibration_key(run: RunSpec) -> str:
    """Runs that share this key train at the same speed: one calibration serves them all."""
    return canonical_json(
        [run.algorithm, run.config_fields(), run.env_id, run.num_envs, run.perturbation]
    )


def calibrate(run: RunSpec, steps: int = CALIBRATION_STEPS) -> Throughput:
    """Train ``run``'s algorithm and config briefly on its env and time it (one torch thread).

    Times are this thread's CPU time (the run's whole work: one torch thread, envs stepped in
    the same thread), so the estimate is what a cell costs a worker with a core of its own,
    whatever else the machine is doing while it calibrates. The training rate is taken between
    the first progress report past half the calibration and the end: start-up, the first
    update's warm-up and DDPG's update-free first ``update_after`` steps stay out of it. The
    evaluation rate is timed on as many parallel envs as the final evaluation uses (an
    agent acts on them in one batch), one episode each.
    """
    arithmetic.require(run.arithmetic)  # calibrated as the study's runs will compute
    env = run.env_spec()
    marks: list[tuple[int, float]] = []

    def mark(progress: Progress) -> None:
        marks.append((progress.env_steps, time.thread_time()))

    t0 = time.thread_time()
    result = train_config(run.algorithm, run.config, env, run.seed, Budget(steps), mark, threads=1)
    t_end = time.thread_time()
    start = next(((n, t) for n, t in marks if n >= steps // 2 and n < result.env_steps), (0, t0))
    train_rate = (result.env_steps - start[0]) / (t_end - start[1])
    parallel = min(run.num_envs, run.evaluation.episodes)
    t0 = time.thread_time()
    ev = evaluate(result.agent, replace(env, num_envs=parallel), parallel, "mean", seed=run.seed)
    eval_rate = float(sum(ev.lengths)) / (time.thread_time() - t0)
    lengths = result.episode_lengths
    mean_len = float(sum(lengths) / len(lengths)) if lengths else math.nan
    return Throughput(train_rate, eval_rate, mean_len, time_limit(run.env_id))


_start: Any = None  # the barrier of calibrate_together's worker processes


def _start_together(barrier: Any) -> None:
    global _start
    _start = barrier


def _calibrate_after_barrier(run: RunSpec, steps: int) -> Throughput:
    _start.wait()
    return calibrate(run, steps)


def calibration_copies(workers: int | None) -> int:
    """How many copies of a setup to calibrate at once: as many as workers will train side by
    side, at most one per core (1 when the workers are not known, as on a Ray cluster)."""
    return min(workers or 1, os.cpu_count() or 1)


def calibrate_together(run: RunSpec, copies: int, steps: int = CALIBRATION_STEPS) -> Throughput:
    """``copies`` calibrations of ``run`` at once, each in its own process, started together:
    what a cell costs when that many workers train side by side, sharing the memory bandwidth
    and the caches. (On this project's 2-core machine, in CPU time, PPO on Walker2d-v5 trained
    10% slower beside a copy of itself and GPPO 1% slower.) The rates are the copies' means."""
    if copies <= 1:
        return calibrate(run, steps)
    context = worker_context()
    barrier = context.Barrier(copies)
    with ProcessPoolExecutor(copies, context, _start_together, (barrier,)) as pool:
        speeds = list(pool.map(_calibrate_after_barrier, [run] * copies, [steps] * copies))
    return Throughput(
        sum(s.train_steps_per_s for s in speeds) / copies,
        sum(s.eval_steps_per_s for s in speeds) / copies,
        speeds[0].mean_episode_length,
        speeds[0].time_limit,
    )


def time_limit(env_id: str) -> int | None:
    """The registered episode cap of ``env_id`` (Gymnasium's ``max_episode_steps``)."""
    steps = gym.spec(env_id).max_episode_steps
    return int(steps) if steps is not None else None


def episode_steps(episodes: int, speed: Throughput) -> tuple[float, float]:
    """Env steps that ``episodes`` episodes take: (floor from the calibration, time-limit cap)."""
    floor = speed.mean_episode_length if math.isfinite(speed.mean_episode_length) else 1.0
    high = float(speed.time_limit) if speed.time_limit is not None else floor
    return episodes * min(floor, high), episodes * high


def estimate_cell(run: RunSpec, speed: Throughput) -> CellEstimate:
    if run.budget_unit == "steps":
        steps = (float(run.budget_amount), float(run.budget_amount))
    else:
        steps = episode_steps(run.budget_amount, speed)
    train_s = (steps[0] / speed.train_steps_per_s, steps[1] / speed.train_steps_per_s)
    episodes = eval_episodes(run, steps[1])
    eval_s = tuple(s / speed.eval_steps_per_s for s in episode_steps(episodes, speed))
    return CellEstimate(run, train_s, (eval_s[0], eval_s[1]))


def eval_episodes(run: RunSpec, train_steps: float) -> int:
    """Every evaluation episode the cell runs in ``train_steps`` env steps of training: the
    final evaluation's and (with ``evaluation.every``) the periodic ones' on each variant, and
    the grid's on each point."""
    evaluation = run.evaluation
    periodic = 0
    if evaluation.every:
        periodic = int(train_steps // evaluation.every) * evaluation.periodic_episodes
    variants = len(run.eval_perturbations)
    finals = evaluation.episodes * len(evaluation.action_modes)  # a whole evaluation per mode
    return variants * (finals + periodic) + len(run.eval_grid) * run.grid_episodes


def estimate(
    plan: Plan,
    workers: int | None,
    on_calibrated: Callable[[RunSpec, Throughput], None] | None = None,
    steps: int = CALIBRATION_STEPS,
    together: int | None = None,
) -> StudyEstimate:
    """Calibrate each distinct training setup of ``plan`` once (``together`` copies at once,
    :func:`calibrate_together`; default :func:`calibration_copies` of ``workers``), then cost
    every cell."""
    together = calibration_copies(workers) if together is None else together
    speeds: dict[str, Throughput] = {}
    for run in plan.runs:
        key = calibration_key(run)
        if key not in speeds:
            speeds[key] = calibrate_together(run, together, steps)
            if on_calibrated is not None:
                on_calibrated(run, speeds[key])
    cells = tuple(estimate_cell(run, speeds[calibration_key(run)]) for run in plan.runs)
    return StudyEstimate(cells, workers)


def _span(seconds: tuple[float, float], unit: float = 3600.0, digits: int = 2) -> str:
    low, high = seconds[0] / unit, seconds[1] / unit
    if math.isclose(low, high, rel_tol=1e-9):
        return f"{low:.{digits}f}"
    return f"{low:.{digits}f}-{high:.{digits}f}"


def estimate_table(est: StudyEstimate) -> Table:
    """Per cell: budget, training and evaluation hours (ranges for episode budgets)."""
    table = Table(title="estimated cost (one worker per cell, one torch thread)")
    for column in ("run", "budget", "train h", "eval h", "total h"):
        table.add_column(column, justify="left" if column in ("run", "budget") else "right")
    for cell in est.cells:
        table.add_row(
            Text(cell.run.name),
            Text(str(cell.run.budget)),
            _span(cell.train_s),
            _span(cell.eval_s),
            _span(cell.total_s),
        )
    return table


def estimate_summary(est: StudyEstimate) -> list[str]:
    """The totals as lines: CPU-hours, and wall time on the workers (or the longest cell)."""
    low, high = est.cpu_hours
    lines = [f"total: {_span((low * 3600, high * 3600))} CPU-hours"]
    wall = est.wall_s
    if wall is not None:
        lines.append(f"wall time on {est.workers} worker(s): {_span(wall)} h")
    else:
        lines.append(
            f"longest cell: {_span(est.longest_cell_s)} h (a floor on the wall time; "
            "pass --workers N for a schedule)"
        )
    return lines
