"""The README's set-up commands are the ones CI runs, and the commands it shows exist."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _blocks(text: str) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL)


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("Install and pass the tests", 1)[1]
    test_command = _blocks(section)[0].strip()
    assert "nox -s lint ci" in test_command
    # The ci session is the type check and the tests, in one environment.
    noxfile = (ROOT / "noxfile.py").read_text()
    body = noxfile.split("def ci(", 1)[1].split("\n@nox.session", 1)[0]
    assert "run_typecheck(session)" in body
    assert "run_tests(session)" in body
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert test_command in ci_lines


def test_the_main_job_runs_a_study_that_exists() -> None:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("Install and run the main job", 1)[1]
    main_job = _blocks(section)[0].strip()
    study = re.search(r"gppo-study run (\S+)", main_job)
    assert study is not None
    assert (ROOT / study.group(1)).is_file()
    assert "-c constraints.txt" in main_job
