# Best parameters found by gppo-study tune: trial 14 of Optuna study
# 'tuning/ppo/InvertedPendulum-v5/a9fcee13beb3' (sqlite:////work/main/runs/tuning/optuna.db), objective (mean final return
# over seeds [0, 1]) 304.85.
# Use it in a study file: algorithms: [{name: ppo, include: ppo-tuned.yaml}]
algorithm: ppo
overrides:
  policy_lr: 0.0009102056357082249
  value_lr: 0.0005211588625764044
  epochs: 8
  clip_eps: 0.10394729189446165
  gae_lambda: 0.99
  hidden:
  - 64
  - 64
