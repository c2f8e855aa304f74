"""The shipped studies (the two editions of the paper comparison, paper-cpu and paper-cpu-2, and
the three GPPO ablation studies) regenerate their reports' tables, byte for byte, offline.

``reports/<study>/store/`` is the study folder of the real run of ``studies/<study>.yaml``
that ``reports/<study>/`` was generated from (its MLflow store and artifacts, without the
model checkpoints). Reporting a copy of it again, as a reader of the report would, must give
exactly the shipped tables: the numbers in the report are the numbers in the data. A change to
how the tables are computed or written must regenerate the shipped report (the command is in
``reports/benchmarks.md``) in the same commit.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gppo.cli import main

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _files(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.mark.parametrize(
    ("study", "extra", "expected"),
    [
        ("paper-cpu", ["--compare", "paper"], ("paper.md", "grid.md", "training_distance.md")),
        (
            "paper-cpu-2",
            ["--compare", "paper"],
            ("paper.md", "protocols.md", "seeds.md", "training_distance.md"),
        ),
        ("gppo-ablation", [], ("training_distance.md", "robustness.md")),
        ("gppo-ablation-protocol", [], ("training_distance.md", "robustness.md")),
        ("gppo-ablation-value-mean", [], ("training_distance.md", "robustness.md")),
    ],
)
def test_the_shipped_store_regenerates_the_shipped_tables_byte_for_byte(
    tmp_path: Path, study: str, extra: list[str], expected: tuple[str, ...]
) -> None:
    shipped_report = ROOT / "reports" / study
    store = tmp_path / "store"
    shutil.copytree(shipped_report / "store", store)
    out = tmp_path / "report"
    argv = ["report", str(ROOT / "studies" / f"{study}.yaml"), "--store", str(store)]
    assert main([*argv, "--out", str(out), *extra]) == 0
    shipped, again = _files(shipped_report / "tables"), _files(out / "tables")
    assert sorted(again) == sorted(shipped)
    for name in expected:
        assert name in shipped
    for name, data in shipped.items():
        assert again[name] == data, f"tables/{name} differs from the shipped one"
