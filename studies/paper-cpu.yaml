# paper-cpu: the GPPO paper's protocol (studies/paper.yaml) cut to fit a 2-core CPU machine.
#
#     gppo-study plan studies/paper-cpu.yaml --estimate   # the 12 runs and what they will cost
#     gppo-study run studies/paper-cpu.yaml
#
# Same tasks, seeds, evaluation and perturbations as the paper; GPPO with the authors' settings
# against PPO configured as the authors' baseline (Stable-Baselines3's PPO with its defaults);
# budgets in env steps instead of the paper's 10,000 (Walker2d-v5) and 15,000 (Humanoid-v5)
# episodes, which are millions of env steps each: a day or more per GPPO run on this CPU.
#
# Differences from the paper's protocol, all forced by the machine or the engine:
#   - budgets: Walker2d-v5 1M env steps, Humanoid-v5 200k (GPPO trains Humanoid-v5 at a small
#     fraction of its Walker2d-v5 speed: 348-d observations and 17 GPs per layer). The paper
#     trained for 10k / 15k episodes; a Walker2d episode is up to 1,000 steps.
#   - PPO: 10 epochs of minibatches of 64, lr 3e-4 for both networks, GAE 0.95, clip 0.2, no KL
#     stop, 64x64 tanh, as SB3's defaults, and updates of 2,048 transitions as SB3's, but
#     collected as 8 envs x 256 steps (SB3: 1 env x 2,048; a study sets parallel envs per task,
#     and GPPO's authors' settings need 8). What else remains of our engine: separate Adam
#     optimisers for the policy and the value network (SB3:
#     one optimiser over a shared loss with vf_coef 0.5), observations and value targets
#     normalised by running statistics (SB3 without VecNormalize normalises neither; the paper
#     does not say whether VecNormalize was used), a state-independent log-std as SB3's.
#   - DDPG (in studies/paper.yaml, not in the paper) is left out to fit the budget.
#   - GPPO: the authors' Walker2d settings, float32 throughout (the engine's default).

name: paper-cpu

seeds: 3

algorithms:
  - name: gppo
  - name: ppo
    overrides:
      gae_lambda: 0.95
      value_lr: 0.0003
      target_kl: null

environments:
  - id: Walker2d-v5
    steps: 1000000
  - id: Humanoid-v5
    steps: 200000

perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=0.5, gravity=1.5, gravity=moon]

evaluation:
  episodes: 100
  every: null
  deterministic: true

executor:
  kind: local
  workers: 2
