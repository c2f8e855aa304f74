"""The best trial's parameters as an overrides file that a study's algorithm entry includes."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from optuna.trial import FrozenTrial

from gppo.errors import UsageError
from gppo.tuning.job import TuningJob
from gppo.tuning.runner import TuningResult
from gppo.tuning.search import decoded_params
from gppo.uris import redact

log = logging.getLogger(__name__)


def export_best(result: TuningResult, job: TuningJob, path: Path) -> FrozenTrial:
    """Write the best trial's parameters as an overrides file a study can ``include``.

    The file holds the algorithm and the tuned parameters (written atomically); an algorithm
    entry ``{name: ppo, include: best.yaml}`` then trains with them.

    Raises:
        UsageError: no trial has completed yet.
    """
    import yaml

    best = result.best
    if best is None:
        raise UsageError(f"{job.optuna_name}: no trial has completed yet, nothing to export")
    params = decoded_params(job.tuning, best.params)
    header = (
        f"# Best parameters found by gppo-study tune: trial {best.number} of Optuna study\n"
        f"# {job.optuna_name!r} ({redact(job.storage)}), objective ({job.tuning.objective} "
        f"final return\n# over seeds {list(job.tuning.seeds)}) {best.value:.6g}.\n"
        f"# Use it in a study file: algorithms: [{{name: {job.tuning.algorithm}, include: "
        f"{path.name}}}]\n"
    )
    body = yaml.safe_dump({"algorithm": job.tuning.algorithm, "overrides": params}, sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(header + body, encoding="utf-8")
    os.replace(tmp, path)
    return best
