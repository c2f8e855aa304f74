"""What the tracking store hands out: the project's own records of MLflow runs and points.

:class:`~gppo.tracking.store.Store` turns MLflow's entities into these at its door, so that no
code outside :mod:`gppo.tracking.store` reads ``run.info`` or ``run.data``. A cell's state is
derived from its runs here, once (:func:`cell_state`), for the runner and the results alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from gppo.tracking.tags import HASH, PARENT


@dataclass(frozen=True)
class MetricPoint:
    """One point of a metric: ``value`` at env step ``step``, logged at ``timestamp`` (ms)."""

    key: str
    value: float
    timestamp: int
    step: int


@dataclass(frozen=True)
class RunRecord:
    """A run as the store holds it.

    Attributes:
        run_id: MLflow's id of the run.
        name: its run name (a cell's ``<row>/<env>/<perturbation>/seed=<n>``).
        status: ``RUNNING``, ``FINISHED``, ``FAILED`` or ``KILLED``.
        start_time: milliseconds since the epoch (``None`` if the store has none).
        end_time: likewise, ``None`` while it runs.
        active: whether it is out of the bin (a soft-deleted run is not).
        artifact_uri: where its artifacts are.
        tags, params: by key, as text.
        metrics: the value MLflow shows for each key (its latest point).
    """

    run_id: str
    name: str
    status: str
    start_time: int | None
    end_time: int | None
    active: bool
    artifact_uri: str
    tags: Mapping[str, str] = field(default_factory=dict)
    params: Mapping[str, str] = field(default_factory=dict)
    metrics: Mapping[str, float] = field(default_factory=dict)

    @property
    def config_hash(self) -> str:
        """A cell run's config hash (empty for other runs)."""
        return self.tags.get(HASH, "")

    @property
    def parent_run_id(self) -> str | None:
        """The run it is nested under, if any."""
        return self.tags.get(PARENT)

    @property
    def finished(self) -> bool:
        return self.status == "FINISHED"


def newest(runs: Sequence[RunRecord]) -> RunRecord:
    """The run started last (one without a start time counts as the oldest)."""
    return max(runs, key=lambda r: r.start_time or 0)


def by_hash(runs: Sequence[RunRecord]) -> dict[str, list[RunRecord]]:
    """Cell runs grouped by config hash, in the order given."""
    out: dict[str, list[RunRecord]] = {}
    for run in runs:
        out.setdefault(run.config_hash, []).append(run)
    return out


def cell_state(runs: Sequence[RunRecord], none: str = "new") -> tuple[str, RunRecord | None]:
    """A cell's state from its runs, and the run that holds its result.

    FINISHED and the newest FINISHED run if any finished; otherwise the newest run's status and
    ``None``; ``none`` and ``None`` for a cell without runs.
    """
    if not runs:
        return none, None
    finished = [r for r in runs if r.finished]
    if finished:
        return "FINISHED", newest(finished)
    return newest(runs).status, None
