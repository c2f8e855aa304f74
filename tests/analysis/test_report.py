"""``gppo-study report`` end to end, on synthetic sqlite stores built like the runner's."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from synthetic_study import GRID, grid_return, write_study_file, write_synthetic_study

from gppo.analysis import figures
from gppo.cli import main
from gppo.spec.plan import expand
from gppo.spec.study_spec import load_study

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

ENVS = ("InvertedPendulum-v5", "Walker2d-v5")
EVALUATE = ("nominal", "gravity=0.5", "gravity=moon", "mass=1.2")
MISSING = "ppo/Walker2d-v5/nominal/seed=1"
FAILED = "ppo/Walker2d-v5/nominal/seed=2"
ALL_FAILED = ("gppo/InvertedPendulum-v5/nominal/seed=0", "gppo/InvertedPendulum-v5/nominal/seed=1")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """GPPO and PPO on InvertedPendulum and Walker2d, 3 seeds, 4 evaluation perturbations."""
    return write_synthetic_study(tmp_path_factory.mktemp("report"), envs=ENVS, evaluate=EVALUATE)


@pytest.fixture(scope="module")
def report(study: Path) -> Path:
    assert main(["report", str(study), "--reps", "200"]) == 0
    return study.parent / "out" / "report"


def _digests(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_the_report_holds_every_table_and_figure(report: Path) -> None:
    names = set(_digests(report))
    tables = ("final", "aggregate", "evaluation", "robustness", "improvement", "paper", "runs")
    for table in (*tables, "seeds", "protocols"):
        assert {f"tables/{table}.{ext}" for ext in ("md", "tex", "csv")} <= names
    for figure in (
        "learning_curves",
        "aggregate",
        "profiles",
        "improvement",
        "robustness",
        "gppo_uncertainty",
    ):
        assert {f"figures/{figure}.png", f"figures/{figure}.pdf"} <= names
    assert {"report.md", "report.html", "provenance.json", "tables/curves.csv"} <= names
    text = (report / "report.md").read_text()
    for heading in (
        "Final performance",
        "Robustness",
        "How many seeds",
        "Beside the paper",
        "Beside the paper, protocol by protocol",
        "Provenance",
    ):
        assert f"## {heading}" in text
    assert "200 resamples" in text
    # What the paper comparison says, in words, under its section.
    paper_section = text.split("## Beside the paper")[1].split("\n## ")[0]
    assert "- Walker2d-v5: the paper has GPPO ahead of PPO (final IQM 2525 [" in paper_section
    assert "- Humanoid-v5: the paper has GPPO behind PPO" in paper_section
    html = (report / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 6
    assert "figures/" not in html.replace("data:image", "")  # nothing linked, all inside
    assert "Robustness grid" not in text  # the study has no grid
    assert not any("grid" in name for name in names)


def test_the_report_shows_no_absolute_path_of_this_machine(study: Path, report: Path) -> None:
    """report.md and report.html name the store relative to the study file's folder; the
    absolute URI (and the study file) stay in provenance.json."""
    store = (study.parent / "out" / "mlflow.db").resolve()
    shown = "MLflow store: the sqlite file `out/mlflow.db`, relative to the folder of the study "
    for name in ("report.md", "report.html"):
        text = (report / name).read_text()
        assert str(study.parent) not in text, f"{name} shows a path of this machine"
        assert str(store) not in text
        assert shown in text.replace("<code>", "`").replace("</code>", "`"), name
    provenance = json.loads((report / "provenance.json").read_text())
    assert provenance["tracking_uri"] == f"sqlite:///{store.as_posix()}"
    assert provenance["study_file"] == str(study.resolve())


def test_the_store_shown_in_a_report() -> None:
    from gppo.analysis.provenance import shown_store

    study = "/home/a/project/studies/quick.yaml"
    assert shown_store("sqlite:////home/a/project/runs/quick/mlflow.db", study) == (
        "MLflow store: the sqlite file `../runs/quick/mlflow.db`, relative to the folder of the "
        "study file `quick.yaml` (absolute in `provenance.json`)"
    )
    assert shown_store("http://127.0.0.1:5000", study) == "MLflow store `http://127.0.0.1:5000`"
    assert "`mlflow.db`" in shown_store("sqlite:////home/a/mlflow.db", None)
    assert "/home/a" not in shown_store("sqlite:////home/a/mlflow.db", None)


def test_tables_hold_the_cells(report: Path) -> None:
    final = pd.read_csv(report / "tables" / "final.csv")
    assert len(final) == 4  # algorithms x tasks
    assert set(final["runs"]) == {3}
    assert final["iqm_low"].le(final["iqm"]).all()
    assert final["iqm"].le(final["iqm_high"]).all()
    gap = final.set_index(["algorithm", "env"])["og"]
    assert gap.loc[("gppo", "InvertedPendulum-v5")] > 0
    assert pd.isna(gap.loc[("gppo", "Walker2d-v5")])  # no known best return
    robust = pd.read_csv(report / "tables" / "robustness.csv")
    assert len(robust) == 4 * len(EVALUATE)
    nominal = robust[robust["eval_perturbation"] == "nominal"]
    assert (nominal["change"] == 0).all()
    moon = robust[robust["eval_perturbation"] == "gravity=moon"]
    assert moon["gravity_scale"].round(4).eq(round(1.62 / 9.81, 4)).all()
    assert robust[robust["eval_perturbation"] == "mass=1.2"]["gravity_scale"].isna().all()
    pairs = pd.read_csv(report / "tables" / "improvement.csv")
    overall = pairs[pairs["task"] == "all tasks"].iloc[0]
    assert overall["point"] > 0.9  # synthetic GPPO is better than PPO everywhere
    paper = pd.read_csv(report / "tables" / "paper.csv")
    assert len(paper) == 4
    walker = paper[paper["env"] == "Walker2d-v5"]
    assert set(walker["our_runs"]) == {3}
    assert set(paper[paper["env"] == "Humanoid-v5"]["our_runs"]) == {0}
    assert "742.16 [686.7, 1081.7]" in (report / "tables" / "paper.md").read_text()


def test_a_rerun_gives_byte_identical_files(study: Path, report: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    assert main(["report", str(study), "--reps", "200", "--out", str(again)]) == 0
    first, second = _digests(report), _digests(again)
    first.pop("provenance.json")  # names the store, which is the same; kept for the check below
    second.pop("provenance.json")
    assert first == second


def test_missing_and_failed_runs_are_listed_and_the_rest_computed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write_synthetic_study(
        tmp_path,
        envs=ENVS,
        evaluate=("nominal", "gravity=0.5"),
        skip={MISSING, ALL_FAILED[0]},
        fail={FAILED, ALL_FAILED[1], "gppo/InvertedPendulum-v5/nominal/seed=2"},
    )
    out = tmp_path / "rep"
    assert main(["report", str(study), "--reps", "100", "--out", str(out)]) == 0
    assert "2 runs used" not in capsys.readouterr().out
    text = (out / "report.md").read_text()
    assert f"missing: `{MISSING}`" in text
    assert f"FAILED: `{FAILED}`" in text
    final = (out / "tables" / "final.md").read_text()
    assert "| ppo | Walker2d-v5 | 1/3* |" in final
    assert "| gppo | InvertedPendulum-v5 | 0/3* | no finished run |" in final
    assert "fewer finished runs than planned" in final
    aggregate = pd.read_csv(out / "tables" / "aggregate.csv")
    # Over Walker2d only (GPPO has no run on InvertedPendulum), with each algorithm's runs.
    assert aggregate.groupby("algorithm")["runs"].first().to_dict() == {"gppo": 3, "ppo": 1}


def test_a_study_without_finished_runs_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write_study_file(tmp_path)
    assert main(["report", str(study)]) == 1
    err = capsys.readouterr().err.strip()
    assert "has no finished runs" in err
    assert "6 missing" in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
    names = [f"{a}/InvertedPendulum-v5/nominal/seed={s}" for a in ("gppo", "ppo") for s in range(2)]
    failed = write_synthetic_study(tmp_path / "failed", seeds=2, fail=names)
    assert main(["report", str(failed)]) == 1
    assert "4 FAILED" in capsys.readouterr().err
    assert not (tmp_path / "failed" / "out" / "report").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["missing.yaml"], "no such study file"),
        (["{study}", "--compare", "nature"], "--compare nature: unknown target"),
        (["{study}", "--reps", "0"], "argument --reps: must be positive"),
        (["{study}", "--reps", "50"], "--reps 50: use at least 100"),
        (["{study}", "--reps", "100", "--quick"], "not allowed with argument"),
        (["{study}", "--out", "{study}"], "is a file"),
        (["{study}", "--out", "{folder}"], "holds other files and no earlier report"),
        (["{study}", "--store", "{folder}/nothing"], "no MLflow sqlite store"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(
    study: Path, args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = study.parent
    argv = [a.format(study=study, folder=folder) for a in args]
    assert main(["report", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1


def test_a_copied_study_folder_reports_offline(study: Path, report: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(study.parent / "out", copy)
    original = study.parent / "out"
    original.rename(tmp_path / "moved-away")  # the store's absolute artifact paths are gone
    try:
        out = tmp_path / "offline"
        assert (
            main(["report", str(study), "--reps", "200", "--store", str(copy), "--out", str(out)])
            == 0
        )
    finally:
        (tmp_path / "moved-away").rename(original)
    tables = sorted((report / "tables").glob("*.csv"))
    for path in tables:
        if path.name != "runs.csv":
            assert (out / "tables" / path.name).read_bytes() == path.read_bytes(), path.name


def test_a_failed_report_leaves_the_previous_one(
    study: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(study), "--reps", "100", "--out", str(out)]) == 0
    (out / "tuning").mkdir()  # what gppo-study tune writes into a study's report folder
    (out / "tuning" / "history.png").write_bytes(b"png")
    before = _digests(out)

    def broken(*args: object) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr(figures, "save", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        main(["report", str(study), "--reps", "100", "--out", str(out)])
    assert _digests(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # no staging folder left
    monkeypatch.undo()
    assert main(["report", str(study), "--reps", "100", "--out", str(out)]) == 0
    assert (out / "tuning" / "history.png").read_bytes() == b"png"


def test_the_report_of_a_study_with_a_grid(tmp_path: Path) -> None:
    """The grid table holds, per algorithm, each run's minimum over the grid's points of the
    mean return it logged there, aggregated over the runs; a heatmap per grid task."""
    study = write_synthetic_study(tmp_path, envs=ENVS, evaluate=("nominal",), grid=GRID)
    assert main(["report", str(study), "--reps", "100"]) == 0
    report = study.parent / "out" / "report"
    grid = pd.read_csv(report / "tables" / "grid.csv").set_index("algorithm")
    assert set(grid["env"]) == {"Walker2d-v5"}  # the grid's one environment
    runs = [r for r in expand(load_study(study)).runs if r.eval_grid]
    for algorithm in ("gppo", "ppo"):
        mine = [r for r in runs if r.algorithm == algorithm]
        worst = [min(grid_return(r, p) for p in r.eval_grid) for r in mine]
        means = [sum(grid_return(r, p) for p in r.eval_grid) / len(r.eval_grid) for r in mine]
        row = grid.loc[algorithm]
        assert (row["runs"], row["points"]) == (3, 6)
        assert row["worst_mean"] == pytest.approx(sum(worst) / 3)
        assert row["worst_iqm"] == pytest.approx(sum(worst) / 3)  # three runs: their mean
        assert row["grid_mean_iqm"] == pytest.approx(sum(means) / 3)
    text = (report / "report.md").read_text()
    assert "## Robustness grid" in text
    assert "4 episodes per point" in text
    assert "](figures/grid_Walker2d-v5.png)" in text
    assert (report / "figures" / "grid_Walker2d-v5.pdf").is_file()
    assert not (report / "figures" / "grid_InvertedPendulum-v5.png").exists()
