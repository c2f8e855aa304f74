"""Training algorithms (PPO, GPPO, DDPG) behind one registry and one entry point."""

from typing import TYPE_CHECKING

from gppo.lazy import lazy_exports

if TYPE_CHECKING:
    from gppo.algorithms.budget import Budget
    from gppo.algorithms.progress import Progress, ProgressCallback
    from gppo.algorithms.registry import ALGORITHMS, AlgorithmEntry, get_algorithm, train
    from gppo.algorithms.result import TrainResult
    from gppo.algorithms.training_state import Checkpointing

__all__ = [
    "ALGORITHMS",
    "AlgorithmEntry",
    "Budget",
    "Checkpointing",
    "Progress",
    "ProgressCallback",
    "TrainResult",
    "get_algorithm",
    "train",
]

# Imported on first use: importing a submodule (the CLI's, the study file's) must not
# pull in every other one, torch and MLflow among them (gppo.lazy).
__getattr__ = lazy_exports(
    __name__,
    {
        "ALGORITHMS": "gppo.algorithms.registry",
        "AlgorithmEntry": "gppo.algorithms.registry",
        "Budget": "gppo.algorithms.budget",
        "Checkpointing": "gppo.algorithms.training_state",
        "Progress": "gppo.algorithms.progress",
        "ProgressCallback": "gppo.algorithms.progress",
        "TrainResult": "gppo.algorithms.result",
        "get_algorithm": "gppo.algorithms.registry",
        "train": "gppo.algorithms.registry",
    },
)
