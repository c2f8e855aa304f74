"""The door to MLflow: every call on a tracking store goes through :class:`Store`.

It retries the transient "database is locked" errors that several processes writing one
sqlite file produce (docs/design.md), so a metric is delayed, never dropped, and it hands out
the project's own records (:mod:`gppo.tracking.records`), never MLflow's entities. The tag
schema is :mod:`gppo.tracking.tags`; a run's metrics reach the store through
:mod:`gppo.tracking.metric_buffer`.
"""

from __future__ import annotations

import fcntl
import logging
import os
import random
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from mlflow.entities import Metric, Param, Run, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from gppo.errors import UsageError
from gppo.tracking.preflight import check_tracking_store
from gppo.tracking.records import MetricPoint, RunRecord, by_hash
from gppo.tracking.tags import role_filter
from gppo.uris import redact, sqlite_path

log = logging.getLogger(__name__)
T = TypeVar("T")

#: MLflow's batch limits (log_batch): metrics, params, tags per call.
MAX_METRICS, MAX_PARAMS, MAX_TAGS = 1000, 100, 100


def _is_transient(err: Exception) -> bool:
    text = str(err).lower()
    return "database is locked" in text or "database table is locked" in text or "busy" in text


def initialize_sqlite(uri: str) -> None:
    """Create the MLflow schema of a sqlite store once, whoever else opens it at the same time,
    and all at once: a store appears complete or not at all.

    MLflow's tracking store creates its tables when it finds them missing, without a lock, so two
    processes opening a new file together (the runner and its workers, or a status command or
    the MLflow UI started as the study begins) can both run the migrations and one fails with
    "table ... already exists". Here the first opener migrates while holding an exclusive lock
    on ``<db>.lock``; the others wait for it and then find the schema complete.

    A new store is made in a file of its own beside the store's path and renamed into place
    when its schema is complete: a creation cut short (a full disk, a kill) leaves no half-made
    store whose leftover migration tables would fail every later attempt.

    Raises:
        UsageError: the store could not be created (the cause in one line); nothing is left.
    """
    path = sqlite_path(uri)
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(f"{path}.lock", "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            if path.exists():  # opening it migrates an older schema, as MLflow does
                MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
            else:
                _create_sqlite(path)
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _create_sqlite(path: Path) -> None:
    making = path.with_name(f".{path.name}.creating-{os.getpid()}")
    try:
        MlflowClient(tracking_uri=f"sqlite:///{making.resolve()}").search_experiments(max_results=1)
        os.replace(making, path)
    except Exception as err:
        raise UsageError(
            f"MLflow store {path}: could not be created: {redact(_root_cause(err))}"
        ) from None
    finally:
        for left in (making, making.with_name(f"{making.name}-journal")):
            left.unlink(missing_ok=True)


def _root_cause(err: BaseException) -> str:
    """The first line of the innermost error under ``err`` (MLflow wraps SQLAlchemy's, which
    wraps sqlite's ``database or disk is full``)."""
    seen: set[int] = set()
    while id(err) not in seen:
        seen.add(id(err))
        inner = getattr(err, "orig", None) or err.__cause__ or err.__context__
        if not isinstance(inner, BaseException):
            break
        err = inner
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _record(run: Run) -> RunRecord:
    """MLflow's run entity as the project's record of it."""
    info, data = run.info, run.data
    return RunRecord(
        run_id=str(info.run_id),
        name=str(info.run_name or ""),
        status=str(info.status),
        start_time=info.start_time,
        end_time=info.end_time,
        active=info.lifecycle_stage == "active",
        artifact_uri=str(info.artifact_uri or ""),
        tags=dict(data.tags),
        params=dict(data.params),
        metrics=dict(data.metrics),
    )


class Store:
    """An MLflow tracking store (sqlite file, server URL, ...) with retries on lock contention.

    Opening one checks it first (:func:`~gppo.tracking.preflight.check_tracking_store`): a
    damaged or foreign sqlite file, or a server that does not answer, is a one-line
    :class:`~gppo.errors.UsageError` before MLflow touches it.
    """

    def __init__(self, uri: str, retry_seconds: float = 120.0) -> None:
        self.uri = uri
        self.retry_seconds = retry_seconds
        check_tracking_store(uri)
        self.call(initialize_sqlite, uri)
        self._client = MlflowClient(tracking_uri=uri)

    def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Call ``fn`` and retry with jittered backoff while the store reports it is locked."""
        deadline = time.monotonic() + self.retry_seconds
        delay = 0.05
        while True:
            try:
                return fn(*args, **kwargs)
            except Exception as err:  # MLflow wraps SQLAlchemy's OperationalError variously
                if not _is_transient(err) or time.monotonic() > deadline:
                    raise
                log.debug("tracking store busy (%s); retrying in %.2fs", err, delay)
                time.sleep(delay * (0.5 + random.random()))
                delay = min(delay * 2, 2.0)

    def experiment(self, name: str, artifact_location: str | None = None) -> str:
        """The id of the experiment called ``name``, created if absent (safe under races).

        ``artifact_location`` applies when it is created; ``None`` lets the store decide (a
        tracking server's artifact root; for a sqlite file MLflow would pick ``./mlruns`` in
        the working directory, so the runner passes a folder of the study's own).
        """
        found = self.find_experiment(name)
        if found is not None:
            return found
        try:
            return str(self.call(self._client.create_experiment, name, artifact_location))
        except MlflowException:  # another process created it first
            found = self.find_experiment(name)
            if found is None:
                raise
            return found

    def study_experiment(self, name: str, output: Path) -> str:
        """The experiment of the study ``name`` whose folder is ``output``, created if absent.

        A sqlite store keeps the artifacts in ``<output>/artifacts``, so the study folder is
        complete and can be copied (MLflow alone would write them to ``./mlruns`` wherever the
        command runs); a tracking server keeps them wherever its artifact root says.
        """
        local = self.uri.startswith("sqlite:")
        return self.experiment(name, (output.resolve() / "artifacts").as_uri() if local else None)

    def parent_run(
        self, experiment_id: str, filter_string: str, tags: Mapping[str, str], run_name: str
    ) -> tuple[str, bool]:
        """A job's parent run: the first matching ``filter_string``, marked RUNNING again (a
        rerun resumes it), or a new one with ``tags``. Returns its id and whether it is new."""
        found = self.runs(experiment_id, filter_string)
        if found:
            run_id = found[0].run_id
            self.reopen(run_id)
            return run_id, False
        return self.create_run(experiment_id, tags, run_name), True

    def create_run(self, experiment_id: str, tags: Mapping[str, str], name: str) -> str:
        """A new run (RUNNING) of the experiment; returns its id."""
        run = self.call(self._client.create_run, experiment_id, tags=dict(tags), run_name=name)
        return str(run.info.run_id)

    def reopen(self, run_id: str) -> None:
        """Mark a run RUNNING again (it is being continued)."""
        self.call(self._client.update_run, run_id, "RUNNING")

    def terminate(self, run_id: str, status: str) -> None:
        """End a run with ``status`` (FINISHED, FAILED, KILLED)."""
        self.call(self._client.set_terminated, run_id, status)

    def delete(self, run_id: str) -> None:
        """Soft-delete a run (it stays in the store, out of searches)."""
        self.call(self._client.delete_run, run_id)

    def get_run(self, run_id: str) -> RunRecord | None:
        """The run with this id, or ``None`` if the store has none (or it cannot be read)."""
        try:
            return _record(self.call(self._client.get_run, run_id))
        except MlflowException:
            return None

    def find_experiment(self, name: str) -> str | None:
        """The id of the experiment called ``name``, or ``None``."""
        found = self.call(self._client.get_experiment_by_name, name)
        return None if found is None else str(found.experiment_id)

    def experiment_artifacts(self, experiment_id: str) -> str:
        """Where the experiment keeps its runs' artifacts (a URI)."""
        return str(self.call(self._client.get_experiment, experiment_id).artifact_location)

    def set_tags(self, run_id: str, tags: Mapping[str, str]) -> None:
        """Set tags of a run (keys from this module's schema)."""
        self.log_batch(run_id, tags=tags)

    def log_text(self, run_id: str, text: str, name: str) -> None:
        """Store ``text`` as the run's artifact ``name``."""
        self.call(self._client.log_text, run_id, text, name)

    def log_artifact(self, run_id: str, path: str | Path) -> None:
        """Store the file at ``path`` as an artifact of the run."""
        self.call(self._client.log_artifact, run_id, str(path))

    def log_artifacts(self, run_id: str, folder: str | Path, artifact_path: str) -> None:
        """Store every file under ``folder`` as artifacts of the run, under ``artifact_path``."""
        self.call(self._client.log_artifacts, run_id, str(folder), artifact_path)

    def download_artifact(self, run_id: str, name: str, into: str | Path) -> Path:
        """Copy the run's artifact ``name`` into the folder ``into``; returns its local path."""
        return Path(self.call(self._client.download_artifacts, run_id, name, str(into)))

    def metric_history(self, run_id: str, key: str) -> list[MetricPoint]:
        """Every point of one of the run's metrics."""
        points = self.call(self._client.get_metric_history, run_id, key)
        return [MetricPoint(m.key, float(m.value), int(m.timestamp), int(m.step)) for m in points]

    def cell_runs(self, experiment_id: str) -> dict[str, list[RunRecord]]:
        """The study's cell runs (active ones) grouped by config hash."""
        return by_hash(self.runs(experiment_id, role_filter("cell")))

    def runs(self, experiment_id: str, filter_string: str = "") -> list[RunRecord]:
        """Every run of the experiment that matches ``filter_string`` (all pages)."""
        out: list[RunRecord] = []
        token = None
        while True:
            page = self.call(
                self._client.search_runs,
                [experiment_id],
                filter_string,
                max_results=1000,
                page_token=token,
            )
            out.extend(_record(run) for run in page)
            token = page.token
            if not token:
                return out

    def log_batch(
        self,
        run_id: str,
        metrics: Iterable[MetricPoint] = (),
        params: Mapping[str, Any] | None = None,
        tags: Mapping[str, Any] | None = None,
    ) -> None:
        """Log any number of metrics, params and tags in as few calls as MLflow allows."""
        metric_list = [Metric(m.key, m.value, m.timestamp, m.step) for m in metrics]
        param_list = [Param(k, str(v)[:6000]) for k, v in (params or {}).items()]
        tag_list = [RunTag(k, str(v)) for k, v in (tags or {}).items()]
        while metric_list or param_list or tag_list:
            self.call(
                self._client.log_batch,
                run_id,
                metric_list[:MAX_METRICS],
                param_list[:MAX_PARAMS],
                tag_list[:MAX_TAGS],
                synchronous=True,
            )
            metric_list = metric_list[MAX_METRICS:]
            param_list = param_list[MAX_PARAMS:]
            tag_list = tag_list[MAX_TAGS:]


_STORES: dict[str, Store] = {}


def shared_store(uri: str) -> Store:
    """One :class:`Store` per URI and process: opening an MLflow sqlite store checks its schema,
    which costs about a second, so a worker pays it once, not once per run."""
    if uri not in _STORES:
        _STORES[uri] = Store(uri)
    return _STORES[uri]
