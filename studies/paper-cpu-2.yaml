# paper-cpu-2: the GPPO paper's comparison, second edition, cut to a 2-core CPU machine.
#
#     gppo-study plan studies/paper-cpu-2.yaml --estimate   # the 40 runs and what they will cost
#     gppo-study run studies/paper-cpu-2.yaml
#     gppo-study report studies/paper-cpu-2.yaml --compare paper
#
# The first edition (studies/paper-cpu.yaml, reports/paper-cpu/) compared GPPO at this
# project's defaults with PPO at Stable-Baselines3's, neither as the paper's authors ran them,
# on 3 seeds and one evaluation mode. This edition compares like with like:
#   - four rows: GPPO and PPO under the authors' protocol (`preset: authors`: their GPPO code's
#     behaviour and values, and their baseline, SB3's PPO at RL Baselines3 Zoo's values on 8
#     envs; docs/paper-protocol.md) and GPPO and PPO under ours (our defaults; PPO at SB3's
#     defaults as in the first edition). The report pairs them by protocol.
#   - 5 seeds (the first edition's 3 resolved no order; its report's "How many seeds" asks for
#     about 50 on Walker2d-v5 at its budgets, so 5 resolve only a difference larger than it saw).
#   - every final evaluation in both modes, 100 episodes each: the authors' (sampled actions,
#     their sampler: one mixture component per vector step shared by the 8 envs, latent
#     variance only; PPO a Gaussian draw), the headline, and the mean action; at nominal
#     gravity and the Moon's (-1.62), since the paper does not say which its evaluation used.
#   - the report sets beside the published numbers the paper's own statistic (the IQM over runs
#     of the training-episode returns at one episode index, with its 100-resample plain
#     bootstrap) as well as rliable's IQM of the final evaluations.
#
# Budgets in env steps, not the paper's 10,000 (Walker2d-v5) and 15,000 (Humanoid-v5) episodes
# (millions of env steps each). `plan --estimate` on the 2-core machine that ran it (an AMD EPYC,
# family 26: Zen 5), before the run: 2.92-4.62 CPU-hours, 1.46-2.33 h on 2 workers (the range is
# the evaluations': from the calibration's short episodes to every episode lasting 1,000 steps);
# GPPO calibrated at 361-477 training env-steps/s on Walker2d-v5 and 97-109 on Humanoid-v5, two
# copies side by side. The top of that range is about 150 minutes, so these budgets are the
# largest that fit it; reports/benchmarks.md sets the measured cost beside the estimate. At 50k
# steps Humanoid-v5 is the first moments of learning (episodes of 50-120 steps in the first
# edition); what its curve shows at that budget is all this machine can say of it.

name: paper-cpu-2

seeds: 5

algorithms:
  - name: gppo
    label: gppo-authors
    preset: authors
  - name: ppo
    label: ppo-authors
    preset: authors
  - name: gppo
  - name: ppo
    overrides:
      gae_lambda: 0.95
      value_lr: 0.0003
      target_kl: null

environments:
  - id: Walker2d-v5
    steps: 200000
  - id: Humanoid-v5
    steps: 50000

perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=moon]

evaluation:
  episodes: 100
  every: null
  modes: [authors, mean]

checkpoint: {every: 50000, seconds: 300}

executor:
  kind: local
  workers: 2
