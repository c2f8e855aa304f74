"""Training algorithms (PPO, DDPG) behind one registry and one entry point."""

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
