"""Executors: where the grid's runs execute. Local processes, or tasks on a Ray cluster.

Both take the same :class:`~gppo.spec.plan.RunSpec` s and call the same
:func:`~gppo.study.cell.execute_run`, and both report through the same events so that the
runner's display and summary do not care which one ran the work.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

from gppo import arithmetic
from gppo.errors import UsageError
from gppo.spec.plan import RunSpec
from gppo.spec.study_spec import StudySpec
from gppo.study.cell import RunOutcome, execute_run
from gppo.study.session import TrackingContext
from gppo.study.workers import run_in_workers, start_server, worker_queue

#: The install that brings Ray, as the README gives it.
RAY_INSTALL = "pip install -c constraints.txt -e .[ray]"


@dataclass(frozen=True)
class Event:
    """Something the display should show: a run started, progressed or ended."""

    name: str
    kind: str  # "started" | "progress" | "ended"
    done: int = 0
    total: int = 0
    outcome: RunOutcome | None = None


EventSink = Callable[[Event], None]


class Executor(Protocol):
    def prepare(self) -> None:
        """Start, in the background, what the runs will need (called once the study has been
        checked and the runner holds its lock, before anything is created in the store)."""

    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]: ...


def _local_worker(run: RunSpec, context: TrackingContext) -> RunOutcome:
    """A worker process: one torch thread (set by ``train``), progress into the queue."""
    updates = worker_queue()
    updates.put(Event(run.name, "started"))

    def progress(name: str, done: int, total: int) -> None:
        updates.put(Event(name, "progress", done, total))

    return execute_run(run, context, progress)


class LocalExecutor:
    """Each run in its own process, ``workers`` at a time (:mod:`gppo.study.workers`)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1

    def prepare(self) -> None:
        start_server()

    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]:
        outcomes: list[RunOutcome] = []

        def ended(index: int, future: Future[RunOutcome]) -> None:
            try:
                outcome = future.result()
            except BrokenProcessPool as error:
                outcome = _worker_died(runs[index], error)
            outcomes.append(outcome)
            events(Event(outcome.name, "ended", outcome=outcome))

        run_in_workers([(_local_worker, (r, context)) for r in runs], self.workers, events, ended)
        return outcomes


def _worker_died(run: RunSpec, error: BrokenProcessPool) -> RunOutcome:
    """The outcome of a run whose worker process died (killed, out of memory, a crash in native
    code). The pool then stops every run it had not finished, so each of them ends FAILED
    this way; the next ``gppo-study run`` runs them again."""
    return RunOutcome(
        run.name,
        run.config_hash,
        "FAILED",
        run_id="",
        seconds=0.0,
        error=f"a worker process died before the run ended ({error})",
    )


def make_executor(spec: StudySpec, workers: int | None = None) -> Executor:
    """The executor the study's ``executor`` section names; ``workers`` overrides a local one's.

    Raises:
        UsageError: the study asks for Ray and Ray cannot be imported here.
    """
    section = spec.executor
    if section.kind == "ray":
        require_ray(spec.where("executor.kind"))
        return RayExecutor(
            section.address, section.resources, spec.arithmetic, spec.where("executor.resources")
        )
    return LocalExecutor(workers or section.workers)


def require_ray(label: str) -> None:
    """Import Ray now, before anything is started or created, and say plainly if it is absent.

    Raises:
        UsageError: ``<label>: ray: Ray is not installed ...``, with the install that brings it.
    """
    try:
        import ray  # noqa: F401  # only users of this executor need Ray installed
    except ImportError as err:
        if err.name == "ray":
            raise UsageError(
                f"{label}: ray: Ray is not installed in this Python environment "
                f"({sys.executable}); install it with {RAY_INSTALL}"
            ) from None
        raise UsageError(f"{label}: ray: Ray is installed but cannot be imported: {err}") from None


class RayExecutor:
    """Each run as a Ray task on an existing cluster (``ray start --head``, or a real one).

    Tasks ask for one CPU each unless the study's ``resources`` say otherwise; the cluster
    decides where they run. Each task's worker process starts with the study's arithmetic
    mode in its environment (a Ray runtime environment: Ray starts workers for it afresh, so
    the mode is set before they import torch). Progress within a run is not
    streamed back (only starts and ends): the MLflow store holds the curves.
    """

    def __init__(
        self,
        address: str,
        resources: Mapping[str, float] | None = None,
        mode: arithmetic.Mode = "native",
        label: str = "executor.resources",
    ) -> None:
        self.address, self.label = address, label
        # Ray's own keywords go to ray.remote as they are; any other name is a custom resource.
        requested = dict(resources or {})
        self.options: dict[str, Any] = {"num_cpus": requested.pop("num_cpus", 1.0)}
        for key in ("num_gpus", "memory"):
            if key in requested:
                self.options[key] = requested.pop(key)
        if requested:
            self.options["resources"] = requested
        self.options["runtime_env"] = {"env_vars": arithmetic.variables(mode)}

    def prepare(self) -> None:
        """Connect to the cluster and make sure a node can run the tasks: one whose resources
        cover what each task asks for. A task no node can place would wait in Ray's queue
        forever without a word; a node that offers it may join for up to
        :data:`PLACE_WAIT_S` seconds (an autoscaler's), then the study is refused.

        Raises:
            UsageError: ``<label>: ...``, naming what no node offers.
        """
        import ray

        ray.init(address=self.address, ignore_reinit_error=True, log_to_driver=False)
        deadline = time.monotonic() + PLACE_WAIT_S
        while missing := unplaceable(self.options, ray.nodes()):  # type: ignore[no-untyped-call, unused-ignore]
            if time.monotonic() >= deadline:
                raise UsageError(
                    f"{self.label}: no node of the Ray cluster at {self.address} can run a task "
                    f"(waited {PLACE_WAIT_S:g} s for one to join): {missing}"
                )
            time.sleep(1.0)

    def run(
        self, runs: Sequence[RunSpec], context: TrackingContext, events: EventSink
    ) -> list[RunOutcome]:
        import ray  # imported here: only users of this executor need Ray installed

        ray.init(address=self.address, ignore_reinit_error=True, log_to_driver=False)
        task = ray.remote(**self.options)(execute_run)
        refs = {task.remote(run, context): run for run in runs}
        for run in runs:
            events(Event(run.name, "started"))
        outcomes: list[RunOutcome] = []
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
                for ref in ready:
                    run = refs.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as error:  # it raised, or its worker died
                        outcome = _task_failed(run, error)
                    outcomes.append(outcome)
                    events(Event(outcome.name, "ended", outcome=outcome))
                if not ready:
                    time.sleep(0.1)
        except BaseException:
            for ref in refs:
                ray.cancel(ref)
            raise
        return outcomes


#: Seconds :meth:`RayExecutor.prepare` waits for a node that can place the tasks.
PLACE_WAIT_S = 60.0
#: Ray's names of the resources its ``ray.remote`` keywords ask for.
_RAY_NAMES = {"num_cpus": "CPU", "num_gpus": "GPU", "memory": "memory"}


def unplaceable(options: Mapping[str, Any], nodes: Sequence[Mapping[str, Any]]) -> str:
    """Why no node of ``nodes`` (``ray.nodes()``) can run a task of ``options`` (the keywords
    for ``ray.remote``), or ``""`` if one alive node offers all it asks for.

    Example: ``"it asks for CPU 8; the most any node offers is 2"``.
    """
    asked = {_RAY_NAMES[k]: float(v) for k, v in options.items() if k in _RAY_NAMES and v}
    asked |= {str(k): float(v) for k, v in dict(options.get("resources") or {}).items()}
    offers = [dict(n.get("Resources") or {}) for n in nodes if n.get("Alive")]
    if any(all(o.get(k, 0.0) >= v for k, v in asked.items()) for o in offers):
        return ""
    if not offers:
        return "it has no node that is alive"
    short = []
    for name, amount in asked.items():
        most = max(o.get(name, 0.0) for o in offers)
        if most < amount:
            short.append(f"{name} {amount:g}; the most any node offers is {most:g}")
    if short:
        return "it asks for " + ", and ".join(short)
    wanted = ", ".join(f"{k} {v:g}" for k, v in asked.items())
    return f"it asks for {wanted}, which no single node offers together"


def _task_failed(run: RunSpec, error: Exception) -> RunOutcome:
    """The outcome of a Ray task that raised, or whose worker process or node died, instead of
    returning its run's outcome (``execute_run`` records a run's own errors itself)."""
    cause = getattr(error, "cause", None)  # RayTaskError: the exception the task raised
    if isinstance(cause, BaseException):
        text = f"{type(cause).__name__}: {cause}"
    else:
        first = next((line for line in str(error).splitlines() if line.strip()), "")
        text = f"{type(error).__name__}: {first}"
    return RunOutcome(
        run.name, run.config_hash, "FAILED", run_id="", seconds=0.0, error=f"Ray task: {text}"
    )
