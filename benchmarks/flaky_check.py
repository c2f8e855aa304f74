"""Run the tests that used to fail on a busy machine N times in a row, under load, and count.

Each round runs the selected tests in a fresh ``pytest`` process while two other processes
spin in a Python busy loop (one per core of a 2-core machine, ``--load`` to change), so that
every test meets a machine busier than a quiet CI runner. The tests are the ones whose
outcome used to depend on the scheduler rather than on the code: waits on other processes,
deadlines equal to the test's limit, free ports picked before the service binds them, wall
times asserted. A line per round, then per test how many rounds it passed:

    python benchmarks/flaky_check.py [--rounds 20] [--load 2] [--tests ID ...] [--out FILE]

Run it from the repository root, in the test environment (pytest-timeout; Ray for the Ray
tests, which skip without it). ``--out`` also writes the outcomes, and pytest's report of each
failure, as JSON after every round, so an interrupted check keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The formerly flaky tests (pytest node ids, relative to the repository root).
FLAKY = (
    "tests/study/test_study_services.py::test_four_workers_on_one_sqlite_store_lose_no_metric",
    "tests/study/test_study_services.py::test_a_study_tracked_by_an_mlflow_server",
    "tests/study/test_study_services.py::test_a_study_on_a_ray_cluster",
    "tests/study/test_study_runner.py::test_an_interrupted_study_completes_on_the_next_run",
    "tests/tuning/test_tuning.py::"
    "test_tuning_resumes_after_an_interruption_without_repeating_finished_trials",
    "tests/tracking/test_results.py::test_the_synthetic_store_holds_one_finished_run_per_cell",
    # Waits on other processes too: a second runner against a running study's lock, a Ray
    # task no node can place (a bounded wait), a store created on a disk that fills up.
    "tests/e2e/test_cli_exit_codes.py::test_a_second_run_of_a_running_study_refuses_with_exit_2",
    "tests/study/test_study_services.py::"
    "test_a_task_no_node_can_place_is_refused_in_bounded_time_before_any_run",
    "tests/tracking/test_preflight.py::"
    "test_a_full_disk_while_the_store_is_made_leaves_nothing_that_blocks_the_rerun",
)

BUSY_LOOP = "while True:\n    pass\n"


def outcomes(junit: Path) -> tuple[dict[str, str], dict[str, str]]:
    """``test id -> passed | failed | error | skipped`` from a pytest JUnit XML report, and
    for each test that failed or errored the end of pytest's report of why (what a round that
    failed under load needs, to be told apart from one that cannot be reproduced)."""
    out, why = {}, {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        path = case.get("classname", "").replace(".", "/")
        name = f"{path}.py::{case.get('name')}"
        kinds = {child.tag: child for child in case}
        if "skipped" in kinds:
            out[name] = "skipped"
        elif "error" in kinds or "failure" in kinds:
            child = kinds.get("failure", kinds.get("error"))
            out[name] = "failed" if "failure" in kinds else "error"
            assert child is not None
            why[name] = (child.get("message", "") + "\n" + (child.text or ""))[-4000:]
        else:
            out[name] = "passed"
    return out, why


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--load", type=int, default=2, help="busy-loop processes (default 2)")
    parser.add_argument("--tests", nargs="+", default=list(FLAKY), metavar="ID")
    parser.add_argument("--out", type=Path, help="also write the counts here (JSON)")
    args = parser.parse_args()

    spinners = [
        subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(max(args.load, 0))
    ]
    passes: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    log: list[dict[str, object]] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for round_ in range(1, args.rounds + 1):
                junit = Path(tmp) / f"round{round_}.xml"
                started = time.monotonic()
                subprocess.run(
                    [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                     f"--junitxml={junit}", *args.tests],
                    cwd=REPO,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    check=False,
                )  # fmt: skip
                seconds = time.monotonic() - started
                result, why = outcomes(junit) if junit.exists() else ({}, {})
                for name, outcome in result.items():
                    seen[name] += outcome != "skipped"
                    passes[name] += outcome == "passed"
                bad = {n: o for n, o in result.items() if o not in ("passed", "skipped")}
                print(
                    f"round {round_}/{args.rounds}: {len(result) - len(bad)} of {len(result)} "
                    f"passed or skipped in {seconds:.0f} s, load average {os.getloadavg()[0]:.1f}"
                    + (f"; not passed: {bad}" if bad else ""),
                    flush=True,
                )
                # The 1-minute load average at the round's end: what the machine was doing
                # besides (other work counts as load too).
                load_avg = round(os.getloadavg()[0], 2)
                log.append(
                    {
                        "round": round_,
                        "seconds": round(seconds, 1),
                        "load_average": load_avg,
                        "outcomes": result,
                        "failures": why,
                    }
                )
                if args.out:
                    args.out.write_text(
                        json.dumps(
                            {"load": args.load, "cpus": os.cpu_count(), "rounds": log},
                            indent=1,
                        )
                    )
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()
    print(f"\n{len(log)} rounds under {args.load} busy-loop processes on {os.cpu_count()} CPUs:")
    for name in sorted(seen | passes):
        print(f"  {passes[name]:3d}/{seen[name]:<3d} passed  {name}")
    skipped = sorted({n for r in log for n, o in r["outcomes"].items() if o == "skipped"})  # type: ignore[attr-defined]
    for name in skipped:
        print(f"  skipped (not counted): {name}")
    return 0 if all(passes[n] == seen[n] for n in seen) else 1


if __name__ == "__main__":
    sys.exit(main())
