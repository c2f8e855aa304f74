"""The shipped paper-cpu study regenerates its report's tables, byte for byte, offline.

``reports/paper-cpu/store/`` is the study folder of the real run of ``studies/paper-cpu.yaml``
that ``reports/paper-cpu/`` was generated from (its MLflow store and artifacts, without the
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

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "reports" / "paper-cpu"


def _files(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


def test_the_shipped_store_regenerates_the_shipped_tables_byte_for_byte(tmp_path: Path) -> None:
    store = tmp_path / "store"
    shutil.copytree(SHIPPED / "store", store)
    out = tmp_path / "report"
    argv = ["report", str(ROOT / "studies" / "paper-cpu.yaml"), "--store", str(store)]
    assert main([*argv, "--out", str(out), "--compare", "paper"]) == 0
    shipped, again = _files(SHIPPED / "tables"), _files(out / "tables")
    assert sorted(again) == sorted(shipped)
    assert "paper.md" in shipped
    assert "grid.md" in shipped
    for name, data in shipped.items():
        assert again[name] == data, f"tables/{name} differs from the shipped one"
