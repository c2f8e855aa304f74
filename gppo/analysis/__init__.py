"""Analysis: a study's tidy result frames into estimates, tables, figures and a report.

Nothing here reads MLflow or runs training: :mod:`gppo.tracking.results` fills the frames
(:mod:`gppo.analysis.frames`), and :func:`gppo.analysis.report.write_report` does the rest.
"""
