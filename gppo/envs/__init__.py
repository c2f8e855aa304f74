"""Environments: the Gymnasium factory, dynamics perturbations, observation normalisation."""

from gppo.envs.make import EnvSpec, check_env_id, final_observations, make_env, make_vector_env
from gppo.envs.normalization import ObservationNormalizer, RunningMeanStd
from gppo.envs.perturbations import NOMINAL, Perturbation, parse_perturbation

__all__ = [
    "NOMINAL",
    "EnvSpec",
    "ObservationNormalizer",
    "Perturbation",
    "RunningMeanStd",
    "check_env_id",
    "final_observations",
    "make_env",
    "make_vector_env",
    "parse_perturbation",
]
