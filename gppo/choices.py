"""The named choices of the algorithms' config fields, as ``Literal`` types.

They live here, apart from the torch code that acts on them, so that the config classes (and
with them a study file's checks) can be imported without torch. Each is re-exported by the
module whose code implements it, and documented there.
"""

from __future__ import annotations

from typing import Literal

#: A hidden layer's activation (``gppo.models.mlp``).
Activation = Literal["tanh", "relu"]

#: How a policy's actions reach the env (``gppo.agent``):
#: ``scaled`` (ours): the policy acts in the canonical box ``[-1, 1]^d``, mapped affinely onto
#: the env's ``[low, high]`` and clipped there;
#: ``clipped`` (Stable-Baselines3's PPO): the policy acts in the env's own units, clipped to
#: ``[low, high]`` (on a box other than ``[-1, 1]``, such as Humanoid-v5's ``[-0.4, 0.4]``, a
#: unit-std start clips most actions);
#: ``raw`` (the GPPO authors' code): the env's own units, unclipped (MuJoCo clamps the force,
#: while the control cost sees the unclipped value).
ActionHandling = Literal["scaled", "clipped", "raw"]

#: How KL early stopping applies ``target_kl`` (``gppo.algorithms.early_stopping``).
KLStopRule = Literal["rollout", "minibatch"]

#: What a time-limit truncation is worth: the value of the episode's last state (``bootstrap``,
#: the textbook choice: the episode was cut, not ended) or nothing (``terminate``).
Truncation = Literal["bootstrap", "terminate"]

#: A linear mean's initial weights: ``scaled`` (ours: ``randn / sqrt(d)``, bias 0, so a hidden
#: layer's mean starts at the inputs' scale whatever their number) or ``gpytorch``
#: (``gpytorch.means.LinearMean``'s: weights and bias both ``randn``).
LinearMeanInit = Literal["scaled", "gpytorch"]
#: A DSPP layer's variational covariance (``gppo.models.dspp``).
CovarianceKind = Literal["mean_field", "full"]

#: GPPO's actor and critic: two DSPPs, or one trunk shared by both
#: (``gppo.models.gp_actor_critic``).
Architecture = Literal["separate", "shared_trunk"]
#: The policy's likelihood noise: one per action dimension (ours) or a global noise plus one per
#: dimension (GPyTorch's ``MultitaskGaussianLikelihood`` at rank 0, the authors' code), which
#: starts at twice the variance: ``2 * (1e-4 + log 2)`` per dimension.
PolicyLikelihood = Literal["per_dimension", "multitask"]

#: The arithmetic of matrix products a config asks for (``gppo.models.matmul_precision``).
MatmulArithmetic = Literal["auto", "float32", "bfloat16"]

#: How a trained policy acts when it is evaluated (``gppo.evaluation``):
#: ``mean``: the policy's mean action (GPPO: the mixture's mean; DDPG: ``mu(s)``);
#: ``sampled``: a draw from the policy as it samples in training (GPPO: its config's
#: ``component_draw`` and ``sample_noise``);
#: ``authors``: a draw as the GPPO authors' code evaluates, with their sampler whatever the
#: config trained with: one mixture component drawn per vector step and shared by all parallel
#: envs, latent variance only (no likelihood noise). For a Gaussian policy (PPO) a draw is a
#: draw, so ``authors`` is ``sampled``; a deterministic policy (DDPG) acts the same in every
#: mode.
ActionMode = Literal["mean", "sampled", "authors"]
