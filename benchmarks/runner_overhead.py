"""Runner plus tracking overhead: a small grid through ``run_study`` against the engine called
directly (the target: under 5% of the training time of the same runs).

The grid: PPO (defaults) on InvertedPendulum-v5, 3 seeds x 20k steps, final evaluation over 10
deterministic episodes, no periodic evaluation. Each round runs it twice, alternating which goes
first:

- (a) direct: the run core (``gppo.run_core.execute``: train, then the final evaluation) for
  each run, sequentially in this process, nothing recorded;
- (b) runner: ``gppo.study.runner.run_study`` with ``LocalExecutor(workers=1)`` and a fresh
  sqlite store: one spawned worker process, one MLflow child run per cell (params, batched
  metrics, config, evaluation CSV, checkpoint, log), the parent run, the lock and the skip check.

Both do exactly the same training and evaluation (the worker calls the same run core on the
same ``RunSpec`` s). Printed per round: the wall time of each and
(b)/(a) - 1. Then (b) is split into the time inside the cells (``RunOutcome.seconds``: training,
evaluation and the tracking calls of each run) and the fixed cost around them (spawning the
worker and the Manager, importing torch and MLflow there, creating the sqlite schema), because
the first grows with a study and the second does not.

    python benchmarks/runner_overhead.py [--rounds 3] [--seeds 3] [--steps 20000]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path

import yaml

from gppo.run_core import execute
from gppo.spec.plan import Plan, expand
from gppo.spec.study_spec import StudySpec, load_study
from gppo.study.executors import Event, LocalExecutor
from gppo.study.runner import run_study

ENV = "InvertedPendulum-v5"


def load(root: Path, seeds: int, steps: int, episodes: int) -> tuple[StudySpec, Plan]:
    """The benchmark's study, written as a study file in ``root`` and loaded as users do."""
    study = {
        "name": "runner-overhead",
        "output": str(root / "out"),
        "seeds": seeds,
        "algorithms": [{"name": "ppo"}],
        "environments": [{"id": ENV, "steps": steps}],
        "evaluation": {"episodes": episodes, "every": None},
        "executor": {"kind": "local", "workers": 1},
    }
    path = root / "study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    spec = load_study(path)
    return spec, expand(spec)


def direct(plan: Plan) -> float:
    """(a): every run of ``plan`` trained and evaluated in this process; wall seconds."""
    started = time.perf_counter()
    for run in plan.runs:
        execute(run.run_plan())  # the run core alone: no MLflow, no worker processes
    return time.perf_counter() - started


def through_runner(seeds: int, steps: int, episodes: int) -> tuple[float, float]:
    """(b): the same grid through ``run_study`` into a fresh sqlite store.

    Returns:
        ``(wall seconds, seconds inside the cells)``.
    """
    with tempfile.TemporaryDirectory(prefix="gppo-overhead-") as tmp:
        spec, plan = load(Path(tmp), seeds, steps, episodes)

        def ignore(event: Event) -> None:
            pass

        started = time.perf_counter()
        result = run_study(spec, plan, LocalExecutor(workers=1), ignore)
        wall = time.perf_counter() - started
    failed = [o for o in result.outcomes if o.status != "FINISHED"]
    if failed or len(result.outcomes) != len(plan.runs):
        raise SystemExit(f"the study did not finish: {failed or result.outcomes}")
    return wall, sum(o.seconds for o in result.outcomes)


def warm_up() -> None:
    """One short untimed run, so that (a)'s first round does not pay for first-use costs
    (MuJoCo model loading, torch kernels) that the worker of (b) pays every round anyway."""
    with tempfile.TemporaryDirectory() as tmp:
        _, plan = load(Path(tmp), 1, 2048, 1)
    direct(plan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--episodes", type=int, default=10, help="final evaluation episodes")
    args = parser.parse_args()
    logging.getLogger("mlflow").setLevel(logging.WARNING)
    logging.getLogger("alembic").setLevel(logging.WARNING)

    with tempfile.TemporaryDirectory() as tmp:
        _, plan = load(Path(tmp), args.seeds, args.steps, args.episodes)
    print(
        f"PPO on {ENV}: {args.seeds} seeds x {args.steps:,} steps, final evaluation "
        f"{args.episodes} episodes, no periodic evaluation; {args.rounds} alternating rounds"
    )
    warm_up()
    a_times, b_times, cell_times = [], [], []
    for round_ in range(args.rounds):
        # Alternate the order, so that drift in the machine's speed favours neither.
        order = ("a", "b") if round_ % 2 == 0 else ("b", "a")
        for which in order:
            if which == "a":
                a_times.append(direct(plan))
            else:
                wall, cells = through_runner(args.seeds, args.steps, args.episodes)
                b_times.append(wall)
                cell_times.append(cells)
        a, b, cells = a_times[-1], b_times[-1], cell_times[-1]
        print(
            f"round {round_ + 1} ({' then '.join(order)}): "
            f"direct {a:6.2f}s  runner {b:6.2f}s  overhead {100 * (b / a - 1):+6.1f}%  "
            f"(inside cells {cells:6.2f}s: {100 * (cells / a - 1):+5.1f}%; "
            f"fixed {b - cells:5.2f}s)"
        )
    a, b, cells = (statistics.median(x) for x in (a_times, b_times, cell_times))
    print(
        f"median: direct {a:.2f}s  runner {b:.2f}s  overhead {100 * (b / a - 1):+.1f}% "
        f"(target < 5%)"
    )
    print(
        f"  of which per-cell (training + evaluation + tracking inside the worker): "
        f"{100 * (cells / a - 1):+.1f}%; fixed start-up and teardown: {b - cells:.2f}s "
        f"({100 * (b - cells) / a:.1f}% of this grid's {a:.0f}s)"
    )


if __name__ == "__main__":
    main()
