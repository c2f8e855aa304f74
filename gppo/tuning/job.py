"""A tuning job: the study's ``tuning`` section resolved against the study (the overrides
trials start from, the evaluation, the storage) and named by what decides a trial's score."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gppo.arithmetic import Mode
from gppo.errors import UsageError
from gppo.spec.evaluation import EvaluationSpec
from gppo.spec.optuna_journal import default_storage, is_journal, journal_path_problem
from gppo.spec.plan import canonical_json
from gppo.spec.study_spec import StudySpec
from gppo.spec.tuning_section import TuningSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TuningJob:
    """Everything a tuning worker needs (picklable: it travels to worker processes).

    Attributes:
        study: the study's name (its MLflow experiment).
        tuning: the ``tuning`` section.
        base: the overrides every trial starts from (the study's own for that algorithm/env).
        evaluation: final and periodic evaluation settings (the study's ``evaluation``).
        storage: the Optuna storage: a database URL or a journal file's absolute path.
        tracking_uri: the MLflow store.
        output: the study's folder (locks, default storage, report figures).
        source: the study file (``None`` for a study built in code).
        arithmetic: the kernels every trial computes with (the study's ``arithmetic``).
    """

    study: str
    tuning: TuningSpec
    base: Mapping[str, Any]
    evaluation: EvaluationSpec
    storage: str
    tracking_uri: str
    output: Path
    source: Path | None = None
    arithmetic: Mode = "native"

    def where(self, field: str) -> str:
        """``<study file>: <field>``, how an error about one of the study's settings begins."""
        return field if self.source is None else f"{self.source}: {field}"

    @property
    def num_envs(self) -> int:
        from gppo.algorithms.registry import get_algorithm

        return self.tuning.num_envs or get_algorithm(self.tuning.algorithm).default_num_envs

    def identity(self) -> dict[str, Any]:
        """What decides a trial's score, as JSON data (hashed into the Optuna study's name).

        Left out on purpose: the trial count (raising it continues the search), the sampler and
        pruner (how the search proceeds, not what a trial means), storage and workers.
        """
        t = self.tuning
        return {
            "algorithm": t.algorithm,
            "env": t.env,
            "perturbation": t.perturbation,
            "num_envs": self.num_envs,
            "budget": {"amount": t.budget.amount, "unit": t.budget.unit},
            "seeds": list(t.seeds),
            "base": dict(self.base),
            "space": {k: v.model_dump(mode="json") for k, v in t.space.items()},
            "objective": t.objective,
            "evaluate": list(t.evaluate),
            "evaluation": self.evaluation.hashed(),
        }

    @property
    def optuna_name(self) -> str:
        """``<study>/<algorithm>/<env>/<hash>``: one Optuna study per distinct search."""
        digest = hashlib.sha256(canonical_json(self.identity()).encode()).hexdigest()[:12]
        return f"{self.study}/{self.tuning.algorithm}/{self.tuning.env}/{digest}"


def tuning_job(spec: StudySpec, storage: str | None = None, workers: int = 1) -> TuningJob:
    """The study's tuning job; ``storage`` overrides the study file's, and without either the
    default depends on ``workers`` (:func:`~gppo.spec.optuna_journal.default_storage`). A
    journal file's path is made absolute (relative to the working directory).

    Raises:
        UsageError: the study has no tuning section, or ``storage`` cannot name a journal file.
    """
    if spec.tuning is None:
        raise UsageError(f"study {spec.name!r} has no tuning section (see studies/tuning.yaml)")
    output = Path(spec.output).resolve()
    url = storage or spec.tuning.storage or default_storage(output, workers)
    if is_journal(url):
        if (problem := journal_path_problem(url)) is not None:
            raise UsageError(f"--storage {url}: {problem}")
        url = str(Path(url).resolve())
    return TuningJob(
        spec.name,
        spec.tuning,
        spec.tuning_base(),
        spec.evaluation,
        url,
        spec.tracking_uri,
        output,
        spec.source,
        spec.arithmetic,
    )
