"""What recording system metrics costs a study: the same grid through ``run_study`` with the
study's ``system_metrics`` off and on, side by side in one process, alternating the order.

The grid: PPO (defaults) on InvertedPendulum-v5, ``--seeds`` seeds x ``--steps`` steps, final
evaluation over 10 deterministic episodes, no periodic evaluation, one local worker, a fresh
sqlite store per study. Variants:

- ``off``: ``system_metrics: false``;
- ``on``: ``system_metrics: true`` at MLflow's default sampling interval (10 s);
- ``on@1s``: the same with ``MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL=1``, ten times the
  samples (a stress case: each sample is a psutil read, a ``get_run`` and a metric batch).

Printed per round: each variant's wall time and the seconds inside its cells
(``RunOutcome.seconds``); then per variant the median over rounds and its ratio to ``off``.

On a shared machine those wall times vary by more than the effect, so the cost is also measured
directly: ``--samples`` iterations of what MLflow's monitor thread does per sample (read
psutil's counters, ``get_run`` to see the run is still RUNNING, aggregate and log one batch of
``system/*`` metrics) against a real sqlite store, in CPU seconds of the calling thread and in
wall seconds. The share of a core the monitor takes is that cost over the sampling interval.

    python benchmarks/system_metrics_overhead.py [--rounds 3] [--seeds 1] [--steps 50000]
        [--samples 200]
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path

import yaml

from gppo.spec.plan import expand
from gppo.spec.study_spec import load_study
from gppo.study.executors import Event, LocalExecutor
from gppo.study.runner import run_study

ENV = "InvertedPendulum-v5"
#: variant -> (system_metrics, MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL or None for MLflow's)
VARIANTS: dict[str, tuple[bool, str | None]] = {
    "off": (False, None),
    "on": (True, None),
    "on@1s": (True, "1"),
}
INTERVAL = "MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL"


def one_study(variant: str, seeds: int, steps: int) -> tuple[float, float, int]:
    """The grid through ``run_study`` as ``variant``: ``(wall s, s inside cells, system
    metric points logged)``."""
    enabled, interval = VARIANTS[variant]
    if interval is None:
        os.environ.pop(INTERVAL, None)
    else:
        os.environ[INTERVAL] = interval  # the spawned worker inherits it
    with tempfile.TemporaryDirectory(prefix="gppo-sysmetrics-") as tmp:
        study = {
            "name": "system-metrics-overhead",
            "output": str(Path(tmp) / "out"),
            "seeds": seeds,
            "system_metrics": enabled,
            "algorithms": [{"name": "ppo"}],
            "environments": [{"id": ENV, "steps": steps}],
            "evaluation": {"episodes": 10, "every": None},
            "executor": {"kind": "local", "workers": 1},
        }
        path = Path(tmp) / "study.yaml"
        path.write_text(yaml.safe_dump(study, sort_keys=False))
        spec = load_study(path)
        plan = expand(spec)

        def ignore(event: Event) -> None:
            pass

        started = time.perf_counter()
        result = run_study(spec, plan, LocalExecutor(workers=1), ignore)
        wall = time.perf_counter() - started
        failed = [o for o in result.outcomes if o.status != "FINISHED"]
        if failed or len(result.outcomes) != len(plan.runs):
            raise SystemExit(f"the study did not finish: {failed or result.outcomes}")
        from mlflow.tracking import MlflowClient

        client = MlflowClient(spec.tracking_uri)
        points = sum(
            len(client.get_metric_history(o.run_id, "system/cpu_utilization_percentage"))
            for o in result.outcomes
        )
    os.environ.pop(INTERVAL, None)
    return wall, sum(o.seconds for o in result.outcomes), points


def per_sample_cost(samples: int) -> tuple[float, float, int]:
    """What one sample of MLflow's monitor costs: ``(thread CPU s, wall s, metrics per
    sample)``, the median over ``samples`` samples logged into a RUNNING run of a fresh sqlite
    store."""
    from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor
    from mlflow.tracking import MlflowClient

    with tempfile.TemporaryDirectory(prefix="gppo-sysmetrics-") as tmp:
        uri = f"sqlite:///{tmp}/mlflow.db"
        client = MlflowClient(uri)
        experiment = client.create_experiment("per-sample", Path(tmp).as_uri())
        run_id = client.create_run(experiment).info.run_id
        monitor = SystemMetricsMonitor(run_id, tracking_uri=uri)
        cpu, wall, width = [], [], 0
        for _ in range(samples):
            started_cpu, started = time.thread_time(), time.perf_counter()
            monitor.collect_metrics()
            assert MlflowClient(uri).get_run(run_id).info.status == "RUNNING"
            metrics = monitor.aggregate_metrics()
            monitor.publish_metrics(metrics)
            monitor.mlflow_logger.flush()  # what the monitor's logger does on most samples
            cpu.append(time.thread_time() - started_cpu)
            wall.append(time.perf_counter() - started)
            width = len(metrics)
        logged = client.get_metric_history(run_id, "system/cpu_utilization_percentage")
        if len(logged) != samples:
            raise SystemExit(f"{len(logged)} of {samples} samples reached the store")
    return statistics.median(cpu), statistics.median(wall), width


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--samples", type=int, default=200, help="per-sample cost: samples")
    args = parser.parse_args()
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # as the CLI: workers stay quiet
    logging.getLogger("mlflow").setLevel(logging.WARNING)
    logging.getLogger("alembic").setLevel(logging.WARNING)
    print(
        f"PPO on {ENV}: {args.seeds} seed(s) x {args.steps:,} steps, one worker; "
        f"variants {', '.join(VARIANTS)}; {args.rounds} rounds, order rotated each round"
    )
    one_study("off", 1, 2048)  # warm-up, untimed: first-use costs of this process
    walls: dict[str, list[float]] = {v: [] for v in VARIANTS}
    cells: dict[str, list[float]] = {v: [] for v in VARIANTS}
    names = list(VARIANTS)
    for round_ in range(args.rounds):
        order = names[round_ % len(names) :] + names[: round_ % len(names)]
        line = []
        for variant in order:
            wall, inside, points = one_study(variant, args.seeds, args.steps)
            walls[variant].append(wall)
            cells[variant].append(inside)
            line.append(f"{variant} {wall:6.2f}s (cells {inside:6.2f}s, {points} samples)")
        print(f"round {round_ + 1}: " + "  ".join(line))
    base_wall, base_cells = statistics.median(walls["off"]), statistics.median(cells["off"])
    for variant in names:
        wall, inside = statistics.median(walls[variant]), statistics.median(cells[variant])
        print(
            f"median {variant:6s}: wall {wall:6.2f}s ({wall / base_wall:.3f} x off), "
            f"inside cells {inside:6.2f}s ({inside / base_cells:.3f} x off)"
        )
    cpu, wall, width = per_sample_cost(args.samples)
    print(
        f"per sample ({width} metrics, median of {args.samples}): {1000 * cpu:.1f} ms CPU, "
        f"{1000 * wall:.1f} ms wall; at MLflow's 10 s interval {100 * cpu / 10:.3f}% of a core "
        f"({100 * wall / 10:.3f}% in wall time), at 1 s {100 * cpu:.2f}%"
    )


if __name__ == "__main__":
    main()
