"""The tuning report's figures, from the Optuna study: optimisation history, parameter
importances and parallel coordinates (PNG and PDF), via Optuna's matplotlib plots."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

log = logging.getLogger(__name__)


def _plots() -> dict[str, Callable[[optuna.Study], Any]]:
    from optuna.visualization import matplotlib as plots

    return {
        "optimization_history": plots.plot_optimization_history,
        "param_importances": plots.plot_param_importances,
        "parallel_coordinate": plots.plot_parallel_coordinate,
        "intermediate_values": plots.plot_intermediate_values,
    }


def write_tuning_figures(study: optuna.Study, folder: Path) -> dict[str, str]:
    """Write each figure as ``<folder>/<name>.png`` and ``.pdf``.

    Returns:
        For each figure, the file it went to or why it was left out (parameter importances
        need at least two completed trials; a study with none has no figures).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    complete = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    folder.mkdir(parents=True, exist_ok=True)
    written: dict[str, str] = {}
    for name, plot in _plots().items():
        if not complete or (name == "param_importances" and len(complete) < 2):
            written[name] = "left out: too few completed trials"
            continue
        # Optuna's plots switch matplotlib to its ggplot style globally; rc_context puts the
        # caller's style back afterwards (a report's seaborn figures keep theirs).
        with warnings.catch_warnings(), matplotlib.rc_context():
            # Optuna marks its matplotlib plots experimental; the figures are what we want.
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            # With one completed trial an axis has a single value; matplotlib widens it and
            # says so. The figure is still right.
            warnings.filterwarnings("ignore", "Attempting to set identical", UserWarning)
            try:
                axes = plot(study)
            except (ValueError, RuntimeError) as err:  # e.g. importances of a constant objective
                written[name] = f"left out: {err}"
                continue
            figure = getattr(axes, "figure", None) or axes.flat[0].figure
            figure.set_size_inches(8, 5)
            figure.tight_layout()
            for suffix in ("png", "pdf"):
                figure.savefig(folder / f"{name}.{suffix}", dpi=120)
            plt.close(figure)
        written[name] = str(folder / f"{name}.png")
    return written
