"""A fresh portable record against the shipped one (``reports/portable/reference.json``).

On the CPU kind that made the record this checks determinism; on any other x86-64 CPU with
AVX2 and FMA it is the cross-machine check of portable arithmetic. Either way the runs must
agree to the last bit; where they do not, the failure says where they part (the first
differing training episode, evaluation episode and tensor of each run).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from portable_reference import RUNS, SEED, cpu_kind, first_difference, make_record

REFERENCE = Path(__file__).resolve().parents[2] / "reports" / "portable" / "reference.json"


def test_the_record_is_of_the_runs_this_suite_makes() -> None:
    """A change to the record's runs needs a new record (tests/portable_reference.py)."""
    reference = json.loads(REFERENCE.read_text())
    assert reference["runs"] == {name: list(options) for name, options in RUNS.items()}
    assert reference["seed"] == SEED
    assert len(reference["commit"]) == 40


def test_first_difference_names_where_two_records_part() -> None:
    reference = json.loads(REFERENCE.read_text())["records"]
    assert first_difference(reference, reference) is None
    changed = json.loads(json.dumps(reference))
    changed["gppo"]["episode_returns"][5] = (1.5).hex()
    first_tensor = next(iter(changed["ddpg"]["tensors"]))
    changed["ddpg"]["tensors"][first_tensor] = "0" * 64
    where = first_difference(changed, reference)
    assert where is not None
    assert "gppo: training episode 5: 1.5 (reference " in where
    assert (
        f"ddpg: 1 of {len(changed['ddpg']['tensors'])} tensors differ, first {first_tensor}"
        in where
    )
    assert "ppo:" not in where.replace("gppo:", "")
    changed["ppo"]["config"] = {**changed["ppo"]["config"], "epochs": 99}
    where = first_difference(changed, reference)
    assert where is not None
    assert "ppo: the run's config changed (epochs " in where


@pytest.mark.slow
def test_a_fresh_portable_record_equals_the_shipped_one(tmp_path: Path) -> None:
    reference = json.loads(REFERENCE.read_text())
    fresh = make_record(tmp_path)
    where = first_difference(fresh, reference["records"])
    made_on = reference["cpu"]
    here = cpu_kind()
    check = (
        "determinism (this CPU kind made the record)"
        if here == made_on
        else f"portability (record made on {made_on['model']} [{made_on['flags']}], "
        f"this is {here['model']} [{here['flags']}])"
    )
    assert where is None, f"{check}: the runs part at {where}"
    for name, record in fresh.items():
        assert record["arithmetic"]["mode"] == "portable", name
