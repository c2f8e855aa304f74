"""System metrics of a cell's run: CPU, memory, disk, network and (where present) GPU use over
time, recorded by MLflow's own monitor (:class:`mlflow.system_metrics.system_metrics_monitor.
SystemMetricsMonitor`) into the run as ``system/*`` metrics.

On by default (the study's ``system_metrics`` field turns it off). MLflow samples every 10 s by
default; its settings change that (``MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL`` seconds,
``MLFLOW_SYSTEM_METRICS_SAMPLES_BEFORE_LOGGING`` samples averaged per point). The figures are the
machine's (psutil's system-wide CPU and memory), not the worker process's alone. GPU use needs
NVIDIA's bindings (``pip install -c constraints.txt -e .[gpu]``); without them, or without a
GPU, MLflow leaves the GPU out. A resumed run goes on from its last system-metrics step.

The monitor is best effort: one that cannot start, or whose store write fails (MLflow then stops
it with a warning), costs the run its system metrics, never the run itself.
"""

from __future__ import annotations

import logging
import threading

from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

log = logging.getLogger(__name__)

#: The prefix MLflow gives every system metric.
PREFIX = "system/"

_lock = threading.Lock()
_monitors: dict[str, SystemMetricsMonitor] = {}


def start(run_id: str, tracking_uri: str, enabled: bool = True, resumed: bool = False) -> None:
    """Start recording the system metrics of run ``run_id`` (nothing when not ``enabled``);
    ``resumed``: the run was reopened, so its steps continue from its last one."""
    if not enabled:
        return
    try:
        monitor = SystemMetricsMonitor(  # type: ignore[no-untyped-call]  # untyped in MLflow
            run_id, resume_logging=resumed, tracking_uri=tracking_uri
        )
        monitor.start()  # type: ignore[no-untyped-call]
    except Exception as err:  # best effort: the run goes on without
        log.warning("run %s: no system metrics (%s: %s)", run_id, type(err).__name__, err)
        return
    with _lock:
        _monitors[run_id] = monitor


def stop(run_id: str) -> None:
    """Stop recording run ``run_id``'s system metrics and write the samples still waiting (a
    run that records none is left alone)."""
    with _lock:
        monitor = _monitors.pop(run_id, None)
    if monitor is not None:
        monitor.finish()  # type: ignore[no-untyped-call]
