"""Tuning with Optuna, end to end on a real Optuna sqlite storage and a real MLflow
store: errors before any trial, every trial recorded in both, resume after ``kill -9``,
pruning, export and include, and same seed -> same suggestions. Budgets are tiny."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import optuna
import pytest
import scipy.stats
from processes import kill_group, start_cli, wait_until
from study_helpers import study_runs, tag_of

from gppo.cli import main
from gppo.spec.study_spec import load_study
from gppo.tuning.job import tuning_job
from gppo.tuning.search import open_study, score

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

BASE = """\
name: tune
output: {out}
seeds: 1
algorithms:
  - {{name: ppo, overrides: {{hidden: [16, 16], rollout_steps: 64}}}}
environments:
  - {{id: Pendulum-v1, steps: 1024, num_envs: 2}}
evaluation: {{episodes: 2, every: 512, periodic_episodes: 1}}
tuning:
  algorithm: ppo
  env: Pendulum-v1
  steps: {steps}
  seeds: {seeds}
  trials: {trials}
  space:
    policy_lr: {{type: float, low: 1.0e-4, high: 1.0e-2, log: true}}
    epochs: {{type: int, low: 2, high: 4}}
    hidden: {{type: categorical, choices: [[8], [16, 16]]}}
  sampler: {{kind: tpe, seed: 3, startup_trials: 2}}
  pruner: {{kind: none}}
"""


def write(tmp_path: Path, steps: int = 512, seeds: int = 1, trials: int = 3, **edits: str) -> Path:
    text = BASE.format(out=tmp_path / "out", steps=steps, seeds=seeds, trials=trials)
    for old, new in edits.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "study.yaml"
    path.write_text(text)
    return path


def trials_of(study_file: Path) -> list[optuna.trial.FrozenTrial]:
    return open_study(tuning_job(load_study(study_file))).get_trials()


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (
            {"low: 1.0e-4, high: 1.0e-2": "low: 1.0e-2, high: 1.0e-4"},
            "tuning.space.policy_lr.low: low",
        ),
        (
            {"low: 1.0e-4, high: 1.0e-2, log": "low: 0, high: 1.0e-2, log"},
            "log scale needs low > 0",
        ),
        ({"    epochs:": "    epohcs:"}, "no hyperparameter 'epohcs'; did you mean epochs?"),
        ({"type: int, low: 2": "type: float, low: 2"}, "tuning.space.epochs.low: ppo.epochs must"),
        ({"kind: tpe": "kind: cmaes"}, "tuning.sampler.kind: must be 'tpe' or 'random'"),
        ({"kind: none": "kind: patient"}, "tuning.pruner.kind: must be 'median'"),
        ({"choices: [[8], [16, 16]]": "choices: [[8], 3]"}, "tuning.space.hidden.choices.1"),
        ({"  trials: 3": "  trials: 0"}, "tuning.trials: must be greater than 0"),
        ({"  algorithm: ppo": "  algorithm: sac"}, "unknown algorithm 'sac'"),
    ],
)
def test_a_bad_tuning_section_fails_before_any_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: dict[str, str], expected: str
) -> None:
    study = write(tmp_path, **edit)
    assert main(["tune", str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "study.yaml:" in err
    assert expected in err
    assert not (tmp_path / "out").exists()  # nothing started, nothing written


def test_a_study_without_tuning_section_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = tmp_path / "study.yaml"
    study.write_text(
        BASE.format(out=tmp_path / "out", steps=1, seeds=1, trials=1).split("tuning:")[0]
    )
    assert main(["tune", str(study)]) == 2
    assert "has no tuning section" in capsys.readouterr().err


def test_a_tiny_tuning_run_records_every_trial_in_optuna_and_mlflow(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = write(tmp_path, seeds=2, trials=3)
    assert main(["tune", str(study)]) == 0
    trials = trials_of(study)
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 3
    assert all(t.params["hidden"] in ("[8]", "[16, 16]") for t in trials)  # lists as JSON text

    runs = {tag_of(r, "trial"): r for r in study_runs(tmp_path / "out", "tune", "trial")}
    assert sorted(runs) == ["0", "1", "2"]
    (parent,) = study_runs(tmp_path / "out", "tune", "tuning")
    assert parent.info.status == "FINISHED"
    for trial in trials:
        run = runs[str(trial.number)]
        assert run.info.status == "FINISHED"
        assert tag_of(run, "trial_state") == "COMPLETE"
        assert run.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert run.data.params["epochs"] == str(trial.params["epochs"])
        assert run.data.metrics["objective"] == pytest.approx(trial.value)
        finals = [run.data.metrics[f"seed:{s}/final_return"] for s in (0, 1)]
        assert trial.value == pytest.approx(np.mean(finals))  # the default objective
        assert len(trial.intermediate_values) == 2  # one periodic evaluation per seed
    out = capsys.readouterr().out
    assert "trial 2 COMPLETE" in out
    figures = tmp_path / "out" / "report" / "tuning"
    for name in ("optimization_history", "param_importances", "parallel_coordinate"):
        check_figure_files(figures, name)


def check_figure_files(folder: Path, name: str) -> None:
    """``name.png`` decodes to an 8 x 5 inch image at 120 dpi that shows data, and ``name.pdf``
    is a PDF document. Axes, ticks and labels are drawn in greys only; Optuna draws the trials
    in colour (markers, lines, bars), so an empty plot has no coloured pixel at all."""
    import matplotlib.image

    image = matplotlib.image.imread(folder / f"{name}.png")[..., :3]
    assert image.shape[:2] == (600, 960), (name, image.shape)
    coloured = int(((image.max(axis=-1) - image.min(axis=-1)) > 0.2).sum())
    assert coloured > 200, f"{name}.png has {coloured} coloured pixels: no data drawn"
    pdf = (folder / f"{name}.pdf").read_bytes()
    assert pdf.startswith(b"%PDF-"), name
    assert pdf.rstrip().endswith(b"%%EOF"), name


def test_the_tuning_figures_show_the_trials(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The figures plot the study's own trials: the optimisation history's points are the
    trials' values in trial order, with the best-so-far line over them, and the parallel
    coordinates have one line per completed trial. Optuna's own plots are kept (the test
    only records what each returned)."""
    from gppo.tuning import figures

    values = [3.0, -1.0, 7.5, 2.0, 9.0]
    study = optuna.create_study(direction="maximize")
    for i, value in enumerate(values):
        study.add_trial(
            optuna.trial.create_trial(
                params={"x": float(i), "n": i % 3},
                distributions={
                    "x": optuna.distributions.FloatDistribution(0.0, 10.0),
                    "n": optuna.distributions.IntDistribution(0, 2),
                },
                value=value,
            )
        )
    drawn: dict[str, object] = {}
    real = figures._plots()

    def recording(name: str) -> object:
        def plot(s: optuna.Study) -> object:
            drawn[name] = out = real[name](s)
            return out

        return plot

    monkeypatch.setattr(figures, "_plots", lambda: {n: recording(n) for n in real})
    written = figures.write_tuning_figures(study, tmp_path)
    assert set(drawn) == set(written) == set(real)
    for name in ("optimization_history", "param_importances", "parallel_coordinate"):
        assert written[name] == str(tmp_path / f"{name}.png")
        check_figure_files(tmp_path, name)

    history = drawn["optimization_history"]
    points = np.concatenate([c.get_offsets() for c in history.collections])  # type: ignore[attr-defined]
    assert sorted(map(tuple, points.tolist())) == [(float(i), v) for i, v in enumerate(values)]
    (best,) = [line for line in history.get_lines() if len(line.get_ydata()) == len(values)]  # type: ignore[attr-defined]
    np.testing.assert_array_equal(best.get_ydata(), np.maximum.accumulate(values))
    parallel = drawn["parallel_coordinate"]
    lines = [c for c in parallel.collections if len(getattr(c, "get_segments", list)()) > 0]  # type: ignore[attr-defined]
    assert sum(len(c.get_segments()) for c in lines) == len(values)


def test_the_same_sampler_seed_and_budget_suggest_the_same_sequence(tmp_path: Path) -> None:
    sequences = []
    for name in ("a", "b"):
        folder = tmp_path / name
        folder.mkdir()
        study = write(folder, trials=4)  # 2 random start-up trials, then TPE's model
        assert main(["tune", str(study)]) == 0
        sequences.append([t.params for t in trials_of(study)])
    assert sequences[0] == sequences[1]
    assert len({str(p) for p in sequences[0]}) == 4  # and it does explore
    other = tmp_path / "c"
    other.mkdir()
    study = write(other, trials=4, **{"seed: 3": "seed: 4"})
    assert main(["tune", str(study)]) == 0
    assert [t.params for t in trials_of(study)] != sequences[0]


PRUNE = {
    "Pendulum-v1, steps: 1024": "InvertedPendulum-v5, steps: 1024",
    "  env: Pendulum-v1": "  env: InvertedPendulum-v5\n  num_envs: 4",
    "evaluation: {episodes: 2, every: 512, periodic_episodes: 1}": (
        "evaluation: {episodes: 3, every: 2048, periodic_episodes: 3}"
    ),
    "hidden: [16, 16], rollout_steps: 64": "hidden: [16, 16], rollout_steps: 128",
    "low: 1.0e-4, high: 1.0e-2": "low: 1.0e-8, high: 1.0e-2",
    "kind: none": "kind: median, startup_trials: 1",
    "  sampler:": "  start_from: [{policy_lr: 0.003}, {policy_lr: 1.0e-8}]\n  sampler:",
}


def test_a_clearly_worse_trial_is_pruned(tmp_path: Path) -> None:
    """A learning rate of 1e-8 learns nothing: it is stopped at its first evaluation."""
    study = write(tmp_path, steps=6144, trials=2, **PRUNE)
    assert main(["tune", str(study)]) == 0
    good, bad = trials_of(study)
    assert (good.params["policy_lr"], good.state.name) == (0.003, "COMPLETE")
    assert (bad.params["policy_lr"], bad.state.name) == (1e-8, "PRUNED")
    assert list(bad.intermediate_values) == [0]  # stopped at once, not trained to the end
    assert bad.intermediate_values[0] < good.intermediate_values[0]
    runs = {tag_of(r, "trial"): r for r in study_runs(tmp_path / "out", "tune", "trial")}
    assert tag_of(runs["1"], "trial_state") == "PRUNED"
    assert runs["1"].info.status == "KILLED"


def test_exported_parameters_load_back_into_a_study(tmp_path: Path) -> None:
    study = write(tmp_path, trials=2)
    best_file = tmp_path / "best.yaml"
    assert main(["tune", str(study), "--export", str(best_file)]) == 0
    best = max(trials_of(study), key=lambda t: t.value or -np.inf)
    uses = tmp_path / "uses.yaml"
    uses.write_text(
        study.read_text()
        .split("tuning:")[0]
        .replace("name: ppo, overrides:", "name: ppo, include: best.yaml, overrides:")
    )
    spec = load_study(uses)
    config = spec.algorithms[0].config("Pendulum-v1")
    assert config.policy_lr == best.params["policy_lr"]
    assert config.epochs == best.params["epochs"]
    assert list(config.hidden) == eval_json(best.params["hidden"])  # tuned wins over inline
    assert config.rollout_steps == 64  # the study's own overrides stay
    assert main(["plan", str(uses)]) == 0
    # A second export to that file, or one onto the study file itself, is refused before any
    # trial, the file as it was; --force replaces it.
    before, study_text = best_file.read_bytes(), study.read_text()
    for target in (best_file, study):
        assert main(["tune", str(study), "--export", str(target)]) == 2
    assert best_file.read_bytes() == before
    assert study.read_text() == study_text
    assert main(["tune", str(study), "--export", str(best_file), "--force"]) == 0


def eval_json(text: str) -> list[int]:
    import json

    return list(json.loads(text))


def test_an_include_for_another_algorithm_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "best.yaml").write_text("algorithm: ddpg\noverrides: {actor_lr: 0.001}\n")
    study = (
        write(tmp_path)
        .read_text()
        .replace("name: ppo, overrides", "name: ppo, include: best.yaml, overrides")
    )
    (tmp_path / "study.yaml").write_text(study)
    assert main(["plan", str(tmp_path / "study.yaml")]) == 2
    err = capsys.readouterr().err
    assert "algorithms.0.include" in err
    assert "not 'ppo'" in err


#: Seconds the interrupted tuner has to finish two trials and start a third (seconds on a quiet
#: machine), and the limit of the test, which then tunes two more trials: generous on purpose,
#: since a slow machine is not a wrong implementation.
RESUME_WAIT_S, RESUME_TIMEOUT_S = 150, 300


@pytest.mark.timeout(RESUME_TIMEOUT_S)
@pytest.mark.parametrize("how", ["SIGKILL", "SIGINT"])
def test_tuning_resumes_after_an_interruption_without_repeating_finished_trials(
    tmp_path: Path, how: str
) -> None:
    """kill -9 (the trial is failed by its stopped heartbeat) or Ctrl-C (failed at once, its
    MLflow run KILLED); either way the rerun keeps the finished trials and runs the rest.

    After a kill -9 the rerun's stale-trial recovery fails the killed trial once its last
    heartbeat is older than the grace period; it waits for that up to grace + interval
    seconds, and the last heartbeat is at most one interval older than the kill, which the
    rerun follows: the wait always suffices, however slow the machine."""
    study = write(tmp_path, steps=2048, trials=50)
    log = tmp_path / "tune.out"
    proc = start_cli(["tune", str(study)], log)

    def third_under_way() -> bool:  # two trials done and a third started: kill it mid-trial
        text = log.read_text()
        return text.count("COMPLETE") >= 2 and "trial 2 started" in text

    try:
        wait_until(third_under_way, "two trials done and a third started", proc, RESUME_WAIT_S, log)
        os.killpg(proc.pid, getattr(signal, how))
        code = proc.wait(timeout=60)
    finally:
        kill_group(proc)
    before = trials_of(study)
    finished = {t.number: t.params for t in before if t.state.name == "COMPLETE"}
    assert len(finished) >= 2
    if how == "SIGKILL":
        assert any(t.state.name == "RUNNING" for t in before)  # the killed one, not yet failed
    else:
        assert code == 130
        assert "RUNNING" not in {t.state.name for t in before}
        (parent,) = study_runs(tmp_path / "out", "tune", "tuning")
        assert parent.info.status == "KILLED"

    # Trials count across reruns: ask for two more than were finished, and resume.
    study.write_text(study.read_text().replace("trials: 50", f"trials: {len(finished) + 2}"))
    assert main(["tune", str(study)]) == 0
    after = trials_of(study)
    assert {t.number: t.params for t in after if t.number in finished} == finished
    states = [t.state.name for t in after]
    assert "RUNNING" not in states
    assert states.count("COMPLETE") == len(finished) + 2  # only the missing ones were run
    killed = [t for t in after if t.state.name == "FAIL"]
    assert len(killed) == 1
    runs = study_runs(tmp_path / "out", "tune", "trial")
    by_trial = {tag_of(r, "trial"): r for r in runs}
    assert len(by_trial) == len(runs) == len(after)  # one MLflow run per trial, none repeated
    status = {"SIGKILL": "FAILED", "SIGINT": "KILLED"}[how]
    assert by_trial[str(killed[0].number)].info.status == status
    assert tag_of(by_trial[str(killed[0].number)], "trial_state") == "FAIL"


def test_two_workers_share_one_storage_and_keep_the_trial_count(tmp_path: Path) -> None:
    study = write(tmp_path, trials=4, **{"kind: tpe": "kind: random"})
    storage = f"sqlite:///{tmp_path / 'elsewhere' / 'search.db'}"  # any SQLAlchemy URL
    assert main(["tune", str(study), "--workers", "2", "--storage", storage]) == 0
    trials = open_study(tuning_job(load_study(study), storage)).get_trials()
    assert not (tmp_path / "out" / "optuna.db").exists()
    assert len(trials) == 4
    assert {t.state.name for t in trials} == {"COMPLETE"}
    assert len(study_runs(tmp_path / "out", "tune", "trial")) == 4


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9])
def test_the_iqm_objective_matches_scipys_trimmed_mean(n: int) -> None:
    values = np.random.default_rng(n).normal(size=n)
    assert score(values, "iqm") == pytest.approx(scipy.stats.trim_mean(values, 0.25))
    assert score(values, "mean") == pytest.approx(values.mean())


def test_the_example_tuning_study_loads() -> None:
    spec = load_study(Path(__file__).resolve().parents[2] / "studies" / "tuning.yaml")
    job = tuning_job(spec)
    assert job.tuning.algorithm == "ppo"
    assert job.base == {"rollout_steps": 256}  # the study's own PPO overrides
    assert job.storage.endswith("/runs/tuning/optuna.db")
    assert job.optuna_name.startswith("tuning/ppo/InvertedPendulum-v5/")
