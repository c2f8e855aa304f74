# tuning: tune PPO on InvertedPendulum-v5 with Optuna, then compare the tuned PPO with GPPO.
#
#     gppo-study tune studies/tuning.yaml --export studies/ppo-tuned.yaml   # the search
#     optuna-dashboard sqlite:///runs/tuning/optuna.db                      # browse it live
#     mlflow ui --backend-store-uri sqlite:///runs/tuning/mlflow.db         # or in MLflow
#
# The `tuning` section says what to search; everything else is an ordinary study, whose
# `evaluation` section also decides how trials are scored (final `episodes`) and pruned
# (every `every` env steps a periodic evaluation of `periodic_episodes`: the intermediate
# values the pruner compares). Trials start from this study's own overrides for the tuned
# algorithm and env (here PPO's), with the suggested parameters on top.
#
# Fields of `tuning`:
#   algorithm, env    what is tuned, on what (any registered algorithm, any Gymnasium id).
#   perturbation      the training dynamics of every trial (default nominal).
#   steps | episodes  the budget of one trial on one seed.
#   seeds             a count N (seeds 0..N-1) or a list: each trial trains once per seed.
#   trials            how many in all, counted across reruns: rerunning `tune` resumes the
#                     search and runs only the missing ones (raise it to search further).
#   space             per hyperparameter (a config field of the algorithm): float (low, high,
#                     log or step), int (low, high, log or step) or categorical (choices, lists
#                     allowed). Bounds and choices are checked against the engine on load.
#   start_from        trials to run before the sampler's own (e.g. the defaults).
#   sampler           kind: tpe (default) or random; seed; startup_trials (TPE's random start).
#                     The same seed and budget give the same suggestions (with one worker).
#   pruner            kind: median (default; startup_trials, warmup_evaluations),
#                     successive_halving, hyperband, or none.
#   objective         mean (default) or iqm of the seeds' final evaluation returns.
#   evaluate          dynamics the objective is evaluated under (default [nominal]); several
#                     are averaged: tune for robustness with [nominal, gravity=0.5, gravity=1.5].
#   storage           an Optuna storage: a database URL (sqlite:///runs/x/optuna.db,
#                     postgresql://...) or an Optuna journal file's path (runs/x/optuna.journal,
#                     relative to the working directory). Default: <output>/optuna.db, or
#                     <output>/optuna.journal when `tune --workers` is above 2 (a search
#                     already in either file stays there).
#
# The search is an Optuna study named <study>/<algorithm>/<env>/<hash of what decides a
# trial's score>: changing the space, the budget, the seeds or the evaluation starts a new
# search rather than mixing incomparable trials; changing `trials`, the sampler or the pruner
# continues the same one. `--workers N` runs N trials at a time on the same storage; a trial
# whose process died (kill -9) is failed on the next run by its stopped heartbeat, and run again.
#
# Then use the result: `include: ppo-tuned.yaml` in an algorithm entry (path relative to this
# file) applies the exported parameters on top of its overrides:
#   algorithms: [{name: ppo, include: ppo-tuned.yaml}, {name: gppo}]

name: tuning

seeds: 3

algorithms:
  - name: ppo
    overrides: {rollout_steps: 256}
  - name: gppo
    overrides: {value_hidden: [8], rollout_steps: 256, epochs: 5, lr: 0.003}

environments:
  - id: InvertedPendulum-v5
    steps: 50000

perturbations:
  train: [nominal]
  evaluate: [nominal, gravity=0.5, gravity=1.5]

evaluation:
  episodes: 10
  every: 5000
  periodic_episodes: 3

tuning:
  algorithm: ppo
  env: InvertedPendulum-v5
  steps: 20000
  seeds: 2
  trials: 20
  space:
    policy_lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
    value_lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
    epochs: {type: int, low: 3, high: 15}
    clip_eps: {type: float, low: 0.1, high: 0.3}
    gae_lambda: {type: categorical, choices: [0.9, 0.95, 0.97, 0.99]}
    hidden: {type: categorical, choices: [[32, 32], [64, 64]]}
  start_from:
    - {policy_lr: 3.0e-4, value_lr: 1.0e-3, epochs: 10, clip_eps: 0.2, gae_lambda: 0.97, hidden: [64, 64]}
  sampler: {kind: tpe, seed: 0, startup_trials: 8}
  pruner: {kind: median, startup_trials: 5, warmup_evaluations: 1}
  objective: mean
