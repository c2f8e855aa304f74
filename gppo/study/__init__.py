"""Studies: a study file validated into a spec, expanded into a plan of hashed runs."""

from gppo.study.plan import Plan, RunSpec, canonical_json, expand, plan_table
from gppo.study.spec import (
    AlgorithmSpec,
    EnvironmentSpec,
    EvaluationSpec,
    ExecutorSpec,
    LocalExecutor,
    PerturbationsSpec,
    RayExecutor,
    StudySpec,
    load_study,
)
from gppo.study.study_file import StudyFileError

__all__ = [
    "AlgorithmSpec",
    "EnvironmentSpec",
    "EvaluationSpec",
    "ExecutorSpec",
    "LocalExecutor",
    "PerturbationsSpec",
    "Plan",
    "RayExecutor",
    "RunSpec",
    "StudyFileError",
    "StudySpec",
    "canonical_json",
    "expand",
    "load_study",
    "plan_table",
]
