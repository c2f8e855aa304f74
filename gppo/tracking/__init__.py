"""The MLflow adapter: the only package that imports MLflow.

:mod:`~gppo.tracking.store` is the door (every call on a store, the project's own records of
runs out of it: :mod:`~gppo.tracking.records`); :mod:`~gppo.tracking.tags` spells every tag;
:mod:`~gppo.tracking.metric_buffer` batches a run's metrics; :mod:`~gppo.tracking.preflight`
checks a store before MLflow or Optuna opens it; :mod:`~gppo.tracking.results` reads a study's
runs into the analysis' tidy frames and :mod:`~gppo.tracking.answer` writes the study's answer
back on its parent run; :mod:`~gppo.tracking.provenance` says what produced a run and
:mod:`~gppo.tracking.system_metrics` records the machine's load during one.
"""
