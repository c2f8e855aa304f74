# paper: the GPPO paper's protocol (arXiv 2511.18214, Cardenas-Cartagena and van der Lende, 2025).
#
#     gppo-study plan studies/paper.yaml     # the 18 runs
#     gppo-study run studies/paper.yaml      # days on a CPU: see the sizing note below
#
# Walker2d-v5 for 10,000 episodes and Humanoid-v5 for 15,000, 3 seeds, GPPO against PPO plus DDPG,
# each trained under nominal dynamics and evaluated for 100 episodes under nominal gravity, half
# and one and a half times gravity, and Moon gravity (the authors' only perturbation).
# The schema is explained section by section at the top of studies/quickstart.yaml.
#
# Published numbers to compare with (final IQM training return, 95% CI; evaluation mean +/- std
# over 100 episodes):
#   Walker2d-v5  PPO  742.16 [686.7, 1081.7], eval 654.8 +/- 117.3
#                GPPO 2525.06 [2155.2, 2904.0], eval 1611.4 +/- 686.1
#   Humanoid-v5  PPO  349.64 [321.4, 377.5], eval 300.4 +/- 78.1
#                GPPO 248.43 [244.1, 252.6], eval 287.4 +/- 20.9
#
# Sizing: 10k Walker2d episodes are a few million env steps. GPPO here runs ~750 env steps/s on
# Walker2d-v5 with one thread (docs/design.md), so each GPPO run takes on the order of a day on a CPU;
# PPO is ~3x faster, DDPG (one update per step) slower. Run it on a cluster with `kind: ray`, or
# locally with one worker per core.

name: paper

seeds: 3

algorithms:
  # GPPO's defaults are the authors' Walker2d settings: 8 envs x 286 steps, minibatch 512,
  # 9 epochs, Adam lr 2.54e-3, gamma 0.999, GAE lambda 0.9, clip 0.156, c1 0.574, c2 2e-6,
  # grad-norm 0.667, beta 0.5, target KL 0.01, M = 128 inducing points, Q = 8 sigma points,
  # jitter 1e-4 as GPyTorch adds it. Their code also behaves differently from ours in several
  # ways (README, GPPO), and they ran Humanoid-v5 at its own settings, not these.
  - name: gppo
  # Not the authors' baseline: they ran Stable-Baselines3's PPO at RL Baselines3 Zoo's values
  # (Walker2d: learning rate 5.05e-5, 20 epochs, clip 0.1, minibatch 512), not at SB3's
  # defaults; this entry is ours at its defaults (64x64 tanh, lr 3e-4, clip 0.2, 10 epochs).
  - name: ppo
  # Not in the paper: the usual off-policy baseline (256x256, 10k random steps, polyak 0.995).
  - name: ddpg

environments:
  - id: Walker2d-v5
    episodes: 10000
  - id: Humanoid-v5
    episodes: 15000

perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=0.5, gravity=1.5, gravity=moon]

evaluation:
  episodes: 100
  every: null             # the paper evaluates the final models only
  deterministic: true

executor:
  kind: local
