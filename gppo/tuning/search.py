"""The Optuna side of a search: storage with heartbeats, the per-trial seeded sampler, the
pruner, the search space as ``suggest_*`` calls, and which trials use the budget."""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, Trial, TrialState

from gppo.errors import UsageError
from gppo.spec.optuna_journal import is_journal
from gppo.spec.tuning_section import CategoricalParam, FloatParam, IntParam, TuningSpec
from gppo.tracking.preflight import check_optuna_storage
from gppo.tuning.job import TuningJob
from gppo.tuning.journal_storage import HeartbeatJournalStorage
from gppo.uris import sqlite_path

log = logging.getLogger(__name__)

#: Seconds between a running trial's heartbeats, and without one before it counts as dead.
HEARTBEAT_S, GRACE_S = 2, 6
#: Trials that used the budget. FAIL counts only when the objective raised (an error that would
#: repeat); a dead or interrupted process's trial is run again.
_USED = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)


def quiet_optuna() -> None:
    """Keep Optuna's own log to warnings: a command that prints a line per trial says the rest."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)


def open_study(job: TuningJob) -> optuna.Study:
    """The job's Optuna study, created on first use, with heartbeats on (sqlite or any RDB, or
    a journal file: :mod:`gppo.spec.optuna_journal`).

    Raises:
        UsageError: the storage is refused by
            :func:`~gppo.tracking.preflight.check_optuna_storage`, or cannot be opened.
    """
    check_optuna_storage(job.storage)
    db = Path(job.storage) if is_journal(job.storage) else sqlite_path(job.storage)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
    storage: optuna.storages.BaseStorage
    try:
        with warnings.catch_warnings():
            # Heartbeats have been "experimental" since Optuna 2.9; they are what fails the
            # trials of a dead process, so we rely on them (pinned in constraints.txt).
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if is_journal(job.storage):
                storage = HeartbeatJournalStorage(Path(job.storage), HEARTBEAT_S, GRACE_S)
            else:
                storage = optuna.storages.RDBStorage(
                    job.storage, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S
                )
    except Exception as err:  # a bad URL or an unreachable database: say which
        raise UsageError(f"cannot open the Optuna storage {job.storage!r}: {err}") from None
    return optuna.create_study(
        study_name=job.optuna_name,
        storage=storage,
        direction="maximize",
        pruner=make_pruner(job),
        load_if_exists=True,
    )


def make_sampler(tuning: TuningSpec, trial_number: int) -> optuna.samplers.BaseSampler:
    """The sampler that proposes trial ``trial_number``: seeded by the sampler seed and the
    number, so suggestions depend only on them and the trials already finished."""
    seed = int(np.random.SeedSequence([tuning.sampler.seed, trial_number]).generate_state(1)[0])
    if tuning.sampler.kind == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=tuning.sampler.startup_trials)


def make_pruner(job: TuningJob) -> optuna.pruners.BasePruner:
    """The pruner the study file asks for."""
    spec = job.tuning.pruner
    if spec.kind == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=spec.startup_trials, n_warmup_steps=spec.warmup_evaluations
        )
    if spec.kind == "successive_halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if spec.kind == "hyperband":
        return optuna.pruners.HyperbandPruner()
    return optuna.pruners.NopPruner()


def _encoded(param: CategoricalParam) -> bool:
    # Optuna's categorical choices must be None, bool, int, float or str: lists (network
    # widths) are suggested as their JSON text and decoded.
    return any(not (c is None or isinstance(c, bool | int | float | str)) for c in param.choices)


def suggest(trial: Trial, name: str, param: FloatParam | IntParam | CategoricalParam) -> Any:
    """Ask ``trial`` for a value of ``name`` from its declared range or choices."""
    if isinstance(param, FloatParam):
        step = None if param.step is None else float(param.step)
        return trial.suggest_float(name, param.low, param.high, log=param.log, step=step)
    if isinstance(param, IntParam):
        return trial.suggest_int(name, param.low, param.high, log=param.log, step=param.step)
    if _encoded(param):
        text = trial.suggest_categorical(name, [json.dumps(c) for c in param.choices])
        return json.loads(str(text))
    return trial.suggest_categorical(name, list(param.choices))


def decoded_params(tuning: TuningSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """A trial's parameters as config values (JSON-encoded choices decoded)."""
    out = {}
    for name, value in params.items():
        param = tuning.space.get(name)
        encoded = isinstance(param, CategoricalParam) and _encoded(param)
        out[name] = json.loads(value) if encoded else value
    return out


def _encoded_start(tuning: TuningSpec, start: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for name, value in start.items():
        param = tuning.space[name]
        encoded = isinstance(param, CategoricalParam) and _encoded(param)
        out[name] = json.dumps(value) if encoded else value
    return out


def used_trials(study: optuna.Study) -> int:
    """Trials that count toward the budget (see :func:`counts_toward_budget`)."""
    return sum(counts_toward_budget(t) for t in study.get_trials(deepcopy=False))


def counts_toward_budget(trial: FrozenTrial) -> bool:
    """Whether ``trial`` used the trial budget (see :data:`_USED`)."""
    return trial.state in _USED or (trial.state == TrialState.FAIL and "error" in trial.user_attrs)


def score(finals: Sequence[float], objective: str) -> float:
    """A trial's objective from its seeds' final returns: their mean, or their interquartile
    mean (the middle 50%, as rliable's IQM: ``floor(n/4)`` dropped at each end)."""
    values = np.sort(np.asarray(finals, dtype=np.float64))
    if objective == "iqm":
        cut = len(values) // 4
        values = values[cut : len(values) - cut]
    return float(values.mean())
