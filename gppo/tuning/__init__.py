"""Hyperparameter tuning with Optuna on the study's engine, MLflow store and study file.

``run_tuning`` runs the trials still missing from the study's ``tuning`` section:

- **Storage.** An Optuna RDB study (sqlite ``<output>/optuna.db`` by default, any SQLAlchemy
  URL by option) named after the study, the algorithm, the env and a hash of everything that
  decides a trial's score, so rerunning ``tune`` resumes it, and changing the space or the
  budget starts a new one instead of mixing incomparable trials. ``trials`` counts across
  reruns: COMPLETE, PRUNED and failed-by-an-error trials use the budget; trials failed because
  their process died (no heartbeat) or was interrupted do not, so they are run again.
- **Heartbeats.** Each running trial records a heartbeat every :data:`HEARTBEAT_S` seconds; on
  resume, trials whose heartbeat stopped (a ``kill -9``, a lost machine) are failed, not left
  RUNNING (Optuna's ``fail_stale_trials``), and their MLflow runs marked FAILED.
- **Workers.** ``workers`` processes share the storage. A file lock around "count the trials,
  create the next" keeps the total exact, and each trial's sampler is seeded by the sampler
  seed and the trial's number, so one worker with the same seed and budget always suggests the
  same sequence, and a resumed run does not repeat the suggestions of the first.
- **Pruning.** The study's periodic evaluations (``evaluation.every``) are the intermediate
  values: the k-th periodic evaluation of a trial, counted across its seeds in order, is
  pruning step k. A pruned trial stops training at once.
- **MLflow.** A parent run (``gppo.role=tuning``) in the study's experiment, and one nested run
  per trial (``gppo.role=trial``) with the suggested parameters, the intermediate values, each
  seed's final return, the objective and the trial's state (COMPLETE, PRUNED, FAIL) as a tag.

The ``tuning`` section of a study file is read by :mod:`gppo.spec.tuning_section`, without
Optuna. Modules here: ``job`` (the section resolved against the study), ``search`` (Optuna
storage, sampler, pruner, space), ``journal_storage`` (the Optuna journal file's storage),
``trial`` (one trial), ``runner`` (``run_tuning``), ``export`` (``--export``), ``figures`` (the
tuning report's figures). This is the only package that imports Optuna.
"""
