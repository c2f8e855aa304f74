"""The study file as data: validated into a spec, expanded into a plan of hashed runs."""

from typing import TYPE_CHECKING

from gppo.lazy import lazy_exports

if TYPE_CHECKING:
    from gppo.spec.algorithm_entry import AlgorithmSpec
    from gppo.spec.environments import EnvironmentSpec, PerturbationsSpec
    from gppo.spec.evaluation import EvaluationSpec
    from gppo.spec.executors import ExecutorSpec, LocalExecutor, RayExecutor
    from gppo.spec.plan import Plan, RunSpec, canonical_json, expand, plan_table
    from gppo.spec.study_file import StudyFileError
    from gppo.spec.study_spec import StudySpec, load_study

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

# Imported on first use: importing a submodule (the CLI's, the study file's) must not
# pull in every other one, torch and MLflow among them (gppo.lazy).
__getattr__ = lazy_exports(
    __name__,
    {
        "AlgorithmSpec": "gppo.spec.algorithm_entry",
        "EnvironmentSpec": "gppo.spec.environments",
        "EvaluationSpec": "gppo.spec.evaluation",
        "ExecutorSpec": "gppo.spec.executors",
        "LocalExecutor": "gppo.spec.executors",
        "PerturbationsSpec": "gppo.spec.environments",
        "Plan": "gppo.spec.plan",
        "RayExecutor": "gppo.spec.executors",
        "RunSpec": "gppo.spec.plan",
        "StudyFileError": "gppo.spec.study_file",
        "StudySpec": "gppo.spec.study_spec",
        "canonical_json": "gppo.spec.plan",
        "expand": "gppo.spec.plan",
        "load_study": "gppo.spec.study_spec",
        "plan_table": "gppo.spec.plan",
    },
)
