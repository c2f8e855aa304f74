"""A session of a study command that runs work (``run``, ``tune``): lock, store, experiment,
parent run, final state.

Both commands do the same around their own work: open the study's MLflow store (checked before
it is opened, so a store that cannot be used leaves nothing behind), hold an exclusive lock on
the study folder (one runner, or one tuner, per study at a time; released even on ``kill -9``),
open or create the study's experiment and their parent run (a rerun reopens it), hand their
workers a :class:`TrackingContext`, and close the parent run with the session's final state:
FINISHED, FAILED, or KILLED when the work was interrupted (or raised).
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from gppo.errors import UsageError
from gppo.study.states import StatePolicy
from gppo.tracking.provenance import git_provenance
from gppo.tracking.store import Store


@dataclass(frozen=True)
class TrackingContext:
    """Where a worker records its run: the store, the experiment, the session's parent run,
    where (and how often) runs save their resumable training state (``None``: they do not), and
    whether runs record their system metrics (:mod:`gppo.tracking.system_metrics`)."""

    uri: str
    experiment_id: str
    parent_run_id: str
    provenance: Mapping[str, str]
    states: StatePolicy | None = None
    system_metrics: bool = False


@contextmanager
def study_lock(output: Path, holder: str = "runner") -> Iterator[None]:
    """Hold an exclusive lock on ``output/.<holder>.lock`` (released even on ``kill -9``): one
    ``holder`` (the ``runner``, the ``tuner``) per study folder at a time."""
    output.mkdir(parents=True, exist_ok=True)
    path = output / f".{holder}.lock"
    with path.open("a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"{output}: another gppo-study {holder} holds this study") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@dataclass(frozen=True)
class ParentRun:
    """How a session finds its parent run (``filter_string``), and how it makes a new one
    (``tags`` from the study's provenance, ``name``)."""

    filter_string: str
    tags: Callable[[Mapping[str, str]], Mapping[str, str]]
    name: str


@dataclass
class Session:
    """An open session: its store, experiment, parent run and provenance; set ``status`` to how
    the work ended (it stays KILLED if the work raises)."""

    store: Store
    experiment_id: str
    parent_run_id: str
    provenance: Mapping[str, str]
    parent_is_new: bool
    status: str = "KILLED"

    def context(
        self, states: StatePolicy | None = None, system_metrics: bool = False
    ) -> TrackingContext:
        """What the session's workers need to record their runs."""
        return TrackingContext(
            self.store.uri,
            self.experiment_id,
            self.parent_run_id,
            self.provenance,
            states,
            system_metrics,
        )


@contextmanager
def study_session(
    uri: str,
    study: str,
    output: Path,
    holder: str,
    parent: ParentRun,
    on_interrupt: Callable[[Session], None] | None = None,
    prepare: Callable[[], None] | None = None,
) -> Iterator[Session]:
    """Open a session of the study ``study`` (see the module docstring).

    Args:
        uri: the study's MLflow store.
        study: the study's name (its experiment).
        output: the study's folder (the lock, a sqlite store's artifacts).
        holder: who holds the lock (``runner``, ``tuner``).
        parent: how to find or make the session's parent run.
        on_interrupt: called before the parent run is closed KILLED (e.g. to end the runs the
            interrupted workers left RUNNING).
        prepare: called once the lock is held, before anything is created in the store (the
            tuner opens its Optuna study there: a storage that fails leaves no parent run).

    Raises:
        UsageError: the store cannot be used, or another ``holder`` holds the study.
    """
    # Opened before the lock, which creates the output folder: a store that cannot be used
    # leaves nothing behind.
    store = Store(uri)
    with study_lock(output, holder):
        if prepare is not None:
            prepare()
        experiment_id = store.study_experiment(study, output)
        provenance = {**git_provenance(), "study": study}
        run_id, new = store.parent_run(
            experiment_id, parent.filter_string, parent.tags(provenance), parent.name
        )
        session = Session(store, experiment_id, run_id, provenance, new)
        try:
            yield session
        finally:
            if session.status == "KILLED" and on_interrupt is not None:
                on_interrupt(session)
            store.terminate(run_id, session.status)
