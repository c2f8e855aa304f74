"""gppo-study: reproducible comparisons of GPPO, PPO and DDPG on perturbed MuJoCo tasks.

The package is layered so that data flows one way (see README):
``envs``, ``models`` and ``algorithms`` form the training engine; ``evaluation`` scores a trained
agent; ``cli`` parses and prints. The engine never imports MLflow, Optuna or the study runner.
"""

from gppo.arithmetic import settle_native_default

__version__ = "0.1.0"

# Before anything computes: MKL's reproducible mode unless the process chose an arithmetic
# (gppo.arithmetic). Every entry point (the CLI, workers, Ray tasks, the tests) imports this.
settle_native_default()
