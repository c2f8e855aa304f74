"""The tag schema of gppo's MLflow runs: every tag key the project writes or reads is spelled here.

A run's role (study, cell, tuning, trial), a cell's config hash and identity, the provenance of
what produced it (git commit, package versions), how it computed (arithmetic and numerics), and
the filters that find runs by them. Functions that read a run's tags take the project's own
:class:`~gppo.tracking.records.RunRecord`.
"""

from __future__ import annotations

import platform
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from gppo.tracking.provenance import package_versions
from gppo.uris import redact

if TYPE_CHECKING:  # types only: the plan needs nothing of tracking, nor the schema of the plan
    from gppo.spec.plan import RunSpec
    from gppo.tracking.records import RunRecord

TAG_PREFIX = "gppo."


def tag(name: str) -> str:
    """The key of gppo's tag ``name`` (``gppo.<name>``)."""
    return f"{TAG_PREFIX}{name}"


#: Tags every gppo run carries: its role (study, cell, tuning, trial) and a cell's config hash.
ROLE, HASH = tag("role"), tag("config_hash")
#: A trial run's Optuna trial number, its final Optuna state, and its Optuna study's name.
TRIAL, TRIAL_STATE, OPTUNA_STUDY = tag("trial"), tag("trial_state"), tag("optuna_study")
#: MLflow's own tag that nests a run under its parent.
PARENT = "mlflow.parentRunId"
VERSION_PREFIX = tag("version.")
#: A run's machine-dependent arithmetic (``TrainResult.numerics``): ``gppo.numerics.<name>``.
NUMERICS_PREFIX = tag("numerics.")
#: What decided a run's kernels (:func:`gppo.arithmetic.describe`): ``gppo.arithmetic.<name>``.
ARITHMETIC_PREFIX = tag("arithmetic.")


def _provenance_tags(provenance: Mapping[str, str], versions: bool) -> dict[str, str]:
    tags = {tag(k): v for k, v in provenance.items()}
    if versions:
        tags |= {f"{VERSION_PREFIX}{k}": v for k, v in package_versions().items()}
    return tags


def study_tags(provenance: Mapping[str, str]) -> dict[str, str]:
    """A study's parent run: its role and what produced it (git commit, study name)."""
    return {ROLE: "study", **_provenance_tags(provenance, versions=False)}


def cell_tags(run: RunSpec, parent_run_id: str, provenance: Mapping[str, str]) -> dict[str, str]:
    """The tags that identify a cell's child run and say what produced it."""
    return {
        PARENT: parent_run_id,
        ROLE: "cell",
        tag("algorithm"): run.algorithm,
        tag("label"): run.shown,
        tag("env"): run.env_id,
        tag("perturbation"): run.perturbation,
        tag("seed"): str(run.seed),
        HASH: run.config_hash,
        **_provenance_tags(provenance, versions=True),
        tag("python"): platform.python_version(),
    }


def _under(prefix: str, values: Mapping[str, str]) -> dict[str, str]:
    """``values`` as tags named ``<prefix><name>``."""
    return {f"{prefix}{k}": v for k, v in values.items()}


def _tags_under(run: RunRecord, prefix: str) -> dict[str, str]:
    """``run``'s tags named ``<prefix><name>``, by name (empty when it has none)."""
    tags = run.tags
    return {k.removeprefix(prefix): v for k, v in tags.items() if k.startswith(prefix)}


def arithmetic_tags(described: Mapping[str, str]) -> dict[str, str]:
    """What decided a run's kernels (:func:`gppo.arithmetic.describe`): ``gppo.arithmetic.*``."""
    return _under(ARITHMETIC_PREFIX, described)


def run_arithmetic(run: RunRecord) -> dict[str, str]:
    """The :func:`arithmetic_tags` of ``run``, by name (empty for runs recorded before them)."""
    return _tags_under(run, ARITHMETIC_PREFIX)


def run_arithmetic_mode(run: RunRecord) -> str:
    """The arithmetic mode ``run`` computed in (``native`` for runs recorded before modes)."""
    return run.tags.get(f"{ARITHMETIC_PREFIX}mode", "native")


def numerics_tags(numerics: Mapping[str, str]) -> dict[str, str]:
    """How a run computed where the machine decides (bfloat16 or float32 products)."""
    return _under(NUMERICS_PREFIX, numerics)


def run_numerics(run: RunRecord) -> dict[str, str]:
    """The :func:`numerics_tags` of ``run``, by name (empty for runs recorded before them)."""
    return _tags_under(run, NUMERICS_PREFIX)


def tuning_tags(
    optuna_study: str, storage: str, algorithm: str, env: str, provenance: Mapping[str, str]
) -> dict[str, str]:
    """A search's parent run: its Optuna study and storage, what it tunes, what produced it."""
    return {
        ROLE: "tuning",
        OPTUNA_STUDY: optuna_study,
        tag("optuna_storage"): redact(storage),
        tag("algorithm"): algorithm,
        tag("env"): env,
        **_provenance_tags(provenance, versions=True),
    }


def trial_tags(
    number: int,
    optuna_study: str,
    algorithm: str,
    env: str,
    parent_run_id: str,
    provenance: Mapping[str, str],
) -> dict[str, str]:
    """A trial's run, nested under its search's parent run."""
    return {
        PARENT: parent_run_id,
        ROLE: "trial",
        TRIAL: str(number),
        OPTUNA_STUDY: optuna_study,
        tag("algorithm"): algorithm,
        tag("env"): env,
        **_provenance_tags(provenance, versions=False),
    }


def role_filter(role: str, running: bool = False, **tags: str) -> str:
    """An MLflow filter for the runs of ``role`` whose gppo tags have the given values (and, with
    ``running``, that MLflow still shows RUNNING): ``role_filter("trial", optuna_study=name)``."""
    parts = [f"tags.`{ROLE}` = '{role}'"]
    parts += [f"tags.`{tag(name)}` = '{value}'" for name, value in tags.items()]
    if running:
        parts.append("attributes.status = 'RUNNING'")
    return " and ".join(parts)


def run_tag(run: RunRecord, name: str, default: str = "") -> str:
    """The value of gppo's tag ``name`` on ``run`` (``default`` if it has none)."""
    return str(run.tags.get(tag(name), default))


def run_versions(run: RunRecord) -> dict[str, str]:
    """The package versions a run was tagged with, by package."""
    return {
        k.removeprefix(VERSION_PREFIX): v
        for k, v in run.tags.items()
        if k.startswith(VERSION_PREFIX)
    }


def flatten(prefix: str, value: Any) -> dict[str, Any]:
    """Nested dicts as dotted keys: ``{"a": {"b": 1}} -> {"a.b": 1}`` (MLflow params)."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out |= flatten(f"{prefix}.{k}" if prefix else str(k), v)
        return out
    return {prefix: value}


def metric_key(*parts: str) -> str:
    """A valid MLflow metric key from readable parts (``eval``, ``gravity=0.5``, ``mean``).

    MLflow allows letters, digits, ``_ - . / : `` and spaces; a perturbation's ``=`` becomes
    ``:`` and its ``,`` and brackets become spaces: ``eval/gravity:0.5/return_mean``. Slashes
    inside a part (``loss/policy``) are kept.
    """
    cleaned = [re.sub(r"[^\w.\-: /]", " ", p.replace("=", ":")).strip() for p in parts]
    return "/".join(re.sub(r"\s+", " ", c) for c in cleaned)
