"""What a report says produced it: the study and its hash, the store, the runs' commits,
versions, arithmetic and numerics, and the report's own versions."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import pandas as pd

from gppo.spec.plan import Plan, canonical_json
from gppo.spec.study_spec import StudySpec
from gppo.tracking.provenance import git_provenance, package_versions
from gppo.tracking.records import RunRecord
from gppo.tracking.tags import (
    run_arithmetic,
    run_arithmetic_mode,
    run_numerics,
    run_tag,
    run_versions,
)
from gppo.uris import redact, sqlite_path

#: Packages whose versions decide the report's statistics (the runs' own are in their tags).
REPORT_PACKAGES = ("gppo-study", "rliable", "arch", "numpy", "scipy", "pandas", "matplotlib")


def study_hash(plan: Plan) -> str:
    """One hash for the whole study: of its cells' config hashes, sorted (16 hex digits)."""
    text = canonical_json(sorted(plan.hashes))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _versions(picked: Sequence[RunRecord]) -> dict[str, list[str]]:
    out: dict[str, set[str]] = {}
    for run in picked:
        for package, version in run_versions(run).items():
            out.setdefault(package, set()).add(version)
    return {k: sorted(v) for k, v in sorted(out.items())}


def _numerics(picked: Sequence[RunRecord]) -> dict[str, list[str]]:
    """Per algorithm (entry label), the distinct machine-dependent arithmetic its runs used
    (``name=value``)."""
    out: dict[str, set[str]] = {}
    for run in picked:
        algorithm = run_tag(run, "label", run_tag(run, "algorithm", "unknown"))
        for name, value in run_numerics(run).items():
            out.setdefault(algorithm, set()).add(f"{name}={value}")
    return {k: sorted(v) for k, v in sorted(out.items())}


def _arithmetic(picked: Sequence[RunRecord]) -> dict[str, Any]:
    """The arithmetic modes of the runs (``gppo.arithmetic``), with how many runs used each,
    and the CPUs they ran on (model and the flags the libraries choose kernels by)."""
    modes: dict[str, int] = {}
    cpus: set[str] = set()
    for run in picked:
        mode = run_arithmetic_mode(run)
        modes[mode] = modes.get(mode, 0) + 1
        described = run_arithmetic(run)
        if "cpu" in described:
            cpus.add(f"{described['cpu']} ({described.get('cpu_flags', 'flags unknown')})")
    return {"modes": dict(sorted(modes.items())), "cpus": sorted(cpus)}


def report_provenance(
    spec: StudySpec, plan: Plan, uri: str, cells: pd.DataFrame, picked: Sequence[RunRecord]
) -> dict[str, Any]:
    def tag_values(name: str) -> list[str]:
        return sorted({run_tag(r, name, "unknown") for r in picked})

    mode_of = {r.run_id: run_arithmetic_mode(r) for r in picked}

    return {
        "study": spec.name,
        "study_file": None if spec.source is None else str(spec.source.resolve()),
        "study_hash": study_hash(plan),
        "planned_runs": len(plan.runs),
        "evaluation": spec.evaluation.hashed(),
        **(
            {"evaluate_grid": spec.evaluate_grid.model_dump(mode="json")}
            if spec.evaluate_grid is not None
            else {}
        ),
        "tracking_uri": redact(_absolute(uri)),
        "git_commits": tag_values("git_commit"),
        "numerics": _numerics(picked),
        "arithmetic": _arithmetic(picked),
        "git_dirty": tag_values("git_dirty"),
        "python": tag_values("python"),
        "run_versions": _versions(picked),
        "report_versions": package_versions(REPORT_PACKAGES),
        **{f"report_{k}": v for k, v in git_provenance().items()},
        "runs": [
            {
                "name": row.name,
                "status": row.status,
                "run_id": row.run_id,
                **({"arithmetic": mode_of[row.run_id]} if row.run_id in mode_of else {}),
            }
            for row in cells.itertuples()
        ],
    }


def _absolute(uri: str) -> str:
    """``uri``, with a relative sqlite path made absolute (it is relative to this process's
    working directory, which the provenance of a report does not record)."""
    db = sqlite_path(uri)
    if db is None or db.is_absolute():
        return uri
    return f"sqlite:///{db.resolve().as_posix()}"
