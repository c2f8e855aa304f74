# quickstart: GPPO, PPO and DDPG on InvertedPendulum-v5, 3 seeds, evaluated under three gravities.
#
#     gppo-study plan studies/quickstart.yaml     # the 9 runs, nothing started
#     gppo-study run studies/quickstart.yaml      # about 5 minutes on 2 CPU cores
#
# A study file is data only: YAML tags (!!python/..., !anything) are refused, unknown keys are
# errors, and every value is checked against the engine when the file is loaded, so a typo fails
# at once with <file>:<line>: <field.path>: <what is wrong>, before anything starts.
#
# Sections:
#   name           letters, digits, _ - . ; names the output folder and the MLflow experiment.
#   tracking       an MLflow URI (sqlite:///path/mlflow.db, http://host:5000). Left out: a sqlite
#                  store at <output>/mlflow.db, nothing to start. Browse it with
#                  mlflow ui --backend-store-uri sqlite:///runs/quickstart/mlflow.db
#   output         folder for the study's files (default runs/<name>), relative to where you run.
#   seeds          a count N (seeds 0..N-1) or a list of distinct seeds, e.g. [0, 7, 42].
#   algorithms     each a registered name (gppo, ppo, ddpg) with `overrides` (hyperparameters by
#                  config field name, over the defaults) and `env_overrides` (per env id, over
#                  `overrides`). Unknown names or values of the wrong type are load-time errors.
#   environments   each a Gymnasium id with exactly one budget, `steps` (summed over parallel envs)
#                  or `episodes`, and optionally `num_envs` (default: the algorithm's, 8 for PPO and
#                  GPPO, 1 for DDPG).
#   perturbations  `train`: dynamics to train under, one grid axis (nominal = unchanged).
#                  `evaluate`: every trained model is evaluated under each of these; this is how
#                  robustness to modified gravity is measured. Forms: nominal, gravity=0.5,
#                  gravity=moon, gravity=[0,0,-5], mass=1.2, friction=0.8, combined with commas.
#   evaluation     `episodes` of the final evaluation per variant; `every` env steps between
#                  periodic evaluations during training (null: final only) with `periodic_episodes`
#                  each; `deterministic`: act with the mean action (true) or sample.
#   evaluate_grid  optional: every model is also evaluated on each combination of `gravity`,
#                  `mass` and `friction` scales (e.g. {gravity: [0.5, 1, 2], mass: [0.5, 1, 2]}),
#                  `episodes` each (default 10), on `environments` (default: all); the report
#                  gives the worst case over the grid and the mean (studies/paper-cpu.yaml).
#   executor       kind: local, with `workers` processes (default: the CPU count), or kind: ray,
#                  with `address` (auto, ray://host:10001) and optional per-run `resources`.
#
# The grid is seeds x algorithms x environments x training perturbations: 3 x 3 x 1 x 1 = 9 runs.
# Each run has a hash of everything that determines its result; rerunning the study skips the
# runs already finished with the same hash, so editing one algorithm's overrides reruns only its
# runs.
#
# Sizing, measured on a 2-core AMD EPYC with AVX2 and no matrix units (Zen 3), 2 workers, one
# torch thread per run, 50k steps, this file's evaluations (reports/benchmarks.md):
#   DDPG  98-114 s a cell with 64x64 networks (~570 env steps/s: one gradient step per env step;
#         at 256x256, 3.5 min a cell)
#   GPPO  56-67 s a cell with 128 inducing points
#   PPO   21-22 s a cell
# About 9.5 CPU-minutes for the 9 runs; the study took 5 min 0 s, every final return 1000 under
# all three gravities. Why not 30k or 40k steps: GPPO's periodic evaluations at 41k steps were
# 215 / 989 / 510 (seeds 0-2); it reaches 1000 only in the last 9k (docs/design.md).

name: quickstart

seeds: 3

algorithms:
  # DDPG first: a worker takes the cells in plan order (seed by seed, algorithm by algorithm), and
  # DDPG's cells are the longest, so starting them first leaves the short ones to fill the gaps.
  - name: ddpg
    overrides:
      # 5k uniform-random steps instead of 10k: more of a short budget goes to learning.
      start_steps: 5000
      # 64x64 networks instead of 256x256: InvertedPendulum needs no more, and DDPG's one
      # gradient step per env step then costs less than half as much on a CPU without matrix
      # units (the 256x256 cells took 3.5 min each on a 2-core AMD EPYC with AVX2).
      hidden: [64, 64]
  - name: gppo
    # Suited to a 1-D action task (docs/design.md): a critic hidden width of 8 rather than act_dim = 1
    # (a single GP bottleneck), the default 128 inducing points (64 left two of three seeds
    # short of balancing at 50k steps in a measured run), and the usual PPO rollout/step sizes in place
    # of the authors' Walker2d settings.
    overrides:
      value_hidden: [8]
      rollout_steps: 256
      epochs: 5
      lr: 0.003
      clip_eps: 0.2
      gamma: 0.99
      gae_lambda: 0.95
  - name: ppo
    # Defaults: 64x64 tanh MLPs, 8 envs x 256 steps, normalised observations and value targets.

environments:
  - id: InvertedPendulum-v5
    # 50k steps: enough for all three to balance the pole (PPO gets there at ~30k, GPPO ~40k).
    steps: 50000

perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=0.5, gravity=1.5]

evaluation:
  episodes: 10            # a balanced pole scores 1000 in every episode: 10 tell as much as 20
  every: 10000            # evaluations at 10k, 20k, 30k, 40k steps: robustness curves
  periodic_episodes: 3
  deterministic: true

# Each run saves its resumable training state to <output>/states every 50k env steps or 5
# minutes, whichever comes first: a killed study continues its unfinished runs from there, bit
# for bit, in the same MLflow runs. {every: null} saves none. Not part of a run's config hash.
checkpoint: {every: 50000, seconds: 300}

# Each run's MLflow run records CPU, memory, disk and network use (and GPU use with the [gpu]
# extra on an NVIDIA machine) over time, MLflow's system metrics, every 10 s. false: none. Not
# part of a run's config hash.
system_metrics: true

executor:
  kind: local
  workers: 2

# The kernels every run computes with (gppo.arithmetic). native: this CPU's fastest; the same
# seed gives the same digits on the same CPU kind. portable: kernels every x86-64 CPU with AVX2
# and FMA runs alike, on one thread: the same digits on any such machine, slower (README,
# "The same digits"). Not part of a run's config hash: a study keeps the mode of its runs.
arithmetic: native
