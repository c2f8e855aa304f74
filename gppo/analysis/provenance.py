"""The report's provenance: what produced its numbers (the study's hash, the store, the runs'
commits, Python, arithmetic and packages, and the report's own versions), as its last section.
"""

from __future__ import annotations

import posixpath
from collections.abc import Mapping
from pathlib import PurePosixPath
from typing import Any

from gppo.analysis.document import Section
from gppo.analysis.frames import StudyFrames


def shown_store(uri: str, study_file: str | None) -> str:
    """The MLflow store as the report names it: a sqlite file relative to the study file's
    folder, any other URI (a server's address) as it is.

    A report travels (mailed, committed, archived), and the absolute paths of the machine that
    made it mean nothing elsewhere; ``provenance.json`` keeps them.
    """
    prefix = "sqlite:///"
    if not uri.startswith(prefix):
        return f"MLflow store `{uri}`"
    path = PurePosixPath(uri[len(prefix) :])
    if not path.is_absolute():
        return f"MLflow store: the sqlite file `{path}`"
    if study_file is None:  # frames not read through a study file: the file's name only
        return f"MLflow store: the sqlite file `{path.name}` (full path in `provenance.json`)"
    study = PurePosixPath(study_file)
    relative = posixpath.relpath(path, study.parent)
    return (
        f"MLflow store: the sqlite file `{relative}`, relative to the folder of the study file "
        f"`{study.name}` (absolute in `provenance.json`)"
    )


def arithmetic_of_runs(recorded: Mapping[str, Any] | None) -> str:
    """The provenance item on the runs' arithmetic mode and CPUs: what a rerun elsewhere can
    expect (portable: the same digits on any x86-64 CPU with AVX2 and FMA; native: on the same
    CPU kind)."""
    if not recorded or not recorded.get("modes"):
        return "arithmetic mode of the runs (gppo.arithmetic): not recorded (native)"
    modes = recorded["modes"]
    counts = ", ".join(f"{mode} {n} run{'s' * (n != 1)}" for mode, n in modes.items())
    cpus = "; ".join(recorded.get("cpus", [])) or "not recorded"
    return f"arithmetic mode of the runs (gppo.arithmetic): {counts}; CPUs of the runs: {cpus}"


def provenance_section(frames: StudyFrames) -> Section:
    """What produced the numbers."""
    p: Mapping[str, Any] = frames.provenance
    versions = p.get("run_versions", {})
    items = (
        f"study config hash `{p.get('study_hash', '?')}` over the {p.get('planned_runs', '?')} "
        "planned runs' config hashes",
        shown_store(str(p.get("tracking_uri", "?")), p.get("study_file")),
        "git commit of the runs: "
        + ", ".join(f"`{c}`" for c in p.get("git_commits", []))
        + f" (dirty: {', '.join(p.get('git_dirty', []))})",
        "python of the runs: " + ", ".join(p.get("python", [])),
        "arithmetic of the runs (machine-dependent, gppo.models.matmul_precision): "
        + (
            "; ".join(f"{k} {', '.join(v)}" for k, v in p["numerics"].items())
            if p.get("numerics")
            else "not recorded"
        ),
        arithmetic_of_runs(p.get("arithmetic")),
        "packages of the runs: " + "; ".join(f"{k} {', '.join(v)}" for k, v in versions.items()),
        "report computed with: "
        + "; ".join(f"{k} {v}" for k, v in p.get("report_versions", {}).items())
        + f" at commit `{p.get('report_git_commit', '?')}`"
        + f" (dirty: {p.get('report_git_dirty', '?')})",
        "MLflow run ids of every planned run: `tables/runs.csv` and `provenance.json`",
    )
    return Section("Provenance", (), (), (), items)
