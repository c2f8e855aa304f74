"""The CLI answers without the heavy libraries: ``--help``, ``--version``, a bad argument, a
study file that cannot be read as one and a study file whose fields are wrong import neither
torch nor MLflow nor the statistics.

Held by the modules a fresh interpreter has loaded after each answer, not by a timing (a busy
machine would make a timing fail; an import that slipped back in fails this on any machine).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from gppo.algorithms.catalogue import CONFIGS
from gppo.algorithms.registry import ALGORITHMS

#: Top-level packages that take seconds to import and that no quick answer needs.
HEAVY = ("torch", "mlflow", "rliable", "optuna", "scipy", "pandas", "seaborn")

#: One interpreter answers every case in turn and reports, after each, the exit code and which
#: heavy packages are loaded by then (so the first case that loads one is the one named).
PROBE = """
import json, sys
from gppo.cli import main
cases = json.loads(sys.argv[1])
for argv in cases:
    code = main(argv)
    heavy = sorted(m for m in json.loads(sys.argv[2]) if m in sys.modules)
    print(json.dumps({"argv": argv, "code": code, "heavy": heavy}), flush=True)
"""


def _study(
    algorithms: str = "[{name: ppo, overrides: {rollout_steps: 64}}]",
    environments: str = "[{id: InvertedPendulum-v5, steps: 1000}]",
    perturbations: str = "{train: [nominal], evaluate: [nominal]}",
    extra: str = "",
) -> str:
    """A valid study file's text, with any one section replaced (or one ``extra`` added)."""
    return (
        f"name: s\nseeds: 1\nalgorithms: {algorithms}\nenvironments: {environments}\n"
        f"perturbations: {perturbations}\n{extra}"
    )


#: Study files each wrong in one field, as a user's typo makes them.
WRONG_FIELDS = (
    _study(extra="colour: blue\n"),  # an unknown section
    _study(algorithms="[{name: sac}]"),  # an unknown algorithm
    _study(algorithms="[{name: ppo, overrides: {rollout_step: 64}}]"),  # an unknown hyperparameter
    _study(algorithms="[{name: gppo, overrides: {num_inducing: many}}]"),  # of the wrong type
    _study(algorithms="[{name: ddpg, overrides: {gamma: 1.5}}]"),  # out of its range
    _study(environments="[{id: Walker3d-v5, steps: 1000}]"),  # an env Gymnasium does not know
    _study(perturbations="{train: [gravity=sideways], evaluate: [nominal]}"),  # not a perturbation
)


def _answers(cases: list[list[str]]) -> list[dict[str, object]]:
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(cases), json.dumps(HEAVY)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def test_help_version_bad_arguments_and_unreadable_study_files_import_nothing_heavy(
    tmp_path: Path,
) -> None:
    not_yaml = tmp_path / "not-yaml.yaml"
    not_yaml.write_text("name: [unclosed\n")
    a_list = tmp_path / "a-list.yaml"
    a_list.write_text("- name: x\n")
    missing = str(tmp_path / "missing.yaml")
    cases = [
        ["--help"],
        ["--version"],
        ["train", "--help"],
        ["report", "--help"],
        ["no-such-command"],
        ["train", "--seed", "-1"],
        ["train", "--steps", "many"],
        ["run", "--workers", "0", missing],
    ]
    for command in ("run", "plan", "status", "report", "tune"):
        cases += [[command, missing], [command, str(not_yaml)], [command, str(a_list)]]
    for i, text in enumerate(WRONG_FIELDS):
        study = tmp_path / f"wrong-{i}.yaml"
        study.write_text(text)
        cases += [[command, str(study)] for command in ("run", "plan", "status", "report")]
    answers = _answers(cases)
    assert [a["argv"] for a in answers] == cases  # every case answered, none raised
    for answer in answers:
        expected = 0 if "--help" in answer["argv"] or "--version" in answer["argv"] else 2
        assert answer["code"] == expected, answer
        assert answer["heavy"] == [], answer


def test_the_probe_sees_a_heavy_import(tmp_path: Path) -> None:
    """The check can fail: planning a valid study imports the engine."""
    study = tmp_path / "study.yaml"
    study.write_text(_study())
    (answer,) = _answers([["plan", str(study)]])
    assert answer["code"] == 0
    assert "torch" in answer["heavy"]  # type: ignore[operator]


def test_the_catalogue_the_cli_names_is_the_registry() -> None:
    """The CLI's help and the study file's checks name the catalogue's algorithms, torch-free;
    the registry trains each of them, and no other."""
    assert sorted(ALGORITHMS) == sorted(CONFIGS)
    for name, entry in ALGORITHMS.items():
        assert entry.config_cls is CONFIGS[name].config_cls
