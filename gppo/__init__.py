"""gppo-study: reproducible comparisons of GPPO, PPO and DDPG on perturbed MuJoCo tasks.

The package is layered so that data flows one way (see README):
``envs``, ``models`` and ``algorithms`` form the training engine; ``evaluation`` scores a trained
agent; ``cli`` parses and prints. The engine never imports MLflow, Optuna or the study runner.
"""

__version__ = "0.1.0"
