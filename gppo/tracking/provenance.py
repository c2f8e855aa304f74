"""What produced a result: the code's git commit and whether its tree was dirty, and the
versions of the packages that decide the numbers. Recorded with every run, search and report."""

from __future__ import annotations

import subprocess
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

#: Packages that decide a training run's numbers (a cell's or a trial's tags).
RUN_PACKAGES = ("gppo-study", "torch", "gpytorch", "gymnasium", "mujoco", "numpy", "mlflow")


def git_provenance() -> dict[str, str]:
    """The code's git commit and whether the work tree had uncommitted changes."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()

    try:
        return {
            "git_commit": git("rev-parse", "HEAD"),
            "git_dirty": str(bool(git("status", "--porcelain", "--untracked-files=no"))),
        }
    except (OSError, subprocess.SubprocessError):
        return {"git_commit": "unknown", "git_dirty": "unknown"}


def package_versions(names: Iterable[str] = RUN_PACKAGES) -> dict[str, str]:
    """Installed versions of ``names`` (``absent`` for one that is not installed)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
