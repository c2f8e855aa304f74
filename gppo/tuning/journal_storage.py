"""The journal file storage with heartbeats that :mod:`gppo.spec.optuna_journal` describes.

Optuna's ``BaseHeartbeat`` is internal (``optuna.storages._heartbeat``); this class implements
its four methods as Optuna 5.1 (pinned in constraints.txt) calls them, and
``tests/tuning/test_tuning_journal.py`` checks that a killed worker's trial is failed and run again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path

import optuna
from optuna.storages import JournalStorage
from optuna.storages._heartbeat import BaseHeartbeat
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, TrialState


class HeartbeatJournalStorage(JournalStorage, BaseHeartbeat):
    """A journal file storage whose running trials beat (see the module docstring)."""

    def __init__(self, path: Path, interval: int, grace: int) -> None:
        super().__init__(JournalFileBackend(str(path)))
        self._beats = Path(f"{path}.heartbeats")
        self._interval, self._grace = interval, grace

    def _beat_file(self, trial_id: int) -> Path:
        return self._beats / str(trial_id)

    def record_heartbeat(self, trial_id: int) -> None:
        """Touch the trial's heartbeat file (Optuna's heartbeat thread calls this)."""
        self._beats.mkdir(exist_ok=True)
        self._beat_file(trial_id).touch()

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        """RUNNING trials of ``study_id`` without a beat for ``grace`` seconds."""
        cutoff = time.time() - self._grace
        stale = []
        for trial in self.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
            try:
                last = self._beat_file(trial._trial_id).stat().st_mtime
            except FileNotFoundError:  # killed before its first beat
                start = trial.datetime_start or datetime.now()
                last = start.timestamp()
            if last < cutoff:
                stale.append(trial._trial_id)
        return stale

    def get_heartbeat_interval(self) -> int:
        return self._interval

    def get_heartbeat_stale_trial_callback(
        self,
    ) -> Callable[[optuna.Study, FrozenTrial], None] | None:
        return None

    def set_trial_state_values(
        self, trial_id: int, state: TrialState, values: Sequence[float] | None = None
    ) -> bool:
        """Optuna's, and a finished trial's heartbeat file removed."""
        changed = super().set_trial_state_values(trial_id, state, values)
        if state.is_finished():
            self._beat_file(trial_id).unlink(missing_ok=True)
        return bool(changed)
