"""Values the engine cannot take are refused at load, by name, for every algorithm: a study or
``--set`` that gives one fails before a worker starts, never as a failed (or, worse, finished)
cell."""

from __future__ import annotations

from typing import Any

import pytest

from gppo.algorithms import get_algorithm
from gppo.errors import UsageError


@pytest.mark.parametrize(
    ("algorithm", "field", "value", "message"),
    [
        ("ppo", "max_grad_norm", -1.0, "max_grad_norm must be positive"),
        ("ppo", "max_grad_norm", 0.0, "max_grad_norm must be positive"),
        ("ppo", "adam_eps", -1e-5, "adam_eps must be positive"),
        ("ppo", "vf_coef", -0.5, "vf_coef must be >= 0"),
        ("ppo", "ent_coef", -0.1, "ent_coef must be >= 0"),
        ("ppo", "hidden", [64, -1], "hidden widths must be positive"),
        ("gppo", "max_grad_norm", -0.6, "max_grad_norm must be positive"),
        ("gppo", "clip_eps", 0.0, "clip_eps must be positive"),
        ("gppo", "adam_eps", 0.0, "adam_eps must be positive"),
        ("gppo", "beta", -0.5, "beta must be >= 0"),
        ("ddpg", "policy_lr", -1e-3, "policy_lr must be positive"),
        ("ddpg", "q_lr", 0.0, "q_lr must be positive"),
        ("ddpg", "gamma", 1.5, "gamma must be in"),
        ("ddpg", "hidden", [0], "hidden widths must be positive"),
        ("ddpg", "exploration_noise", -0.1, "exploration_noise must be >= 0"),
    ],
)
def test_an_out_of_range_value_is_refused_by_name(
    algorithm: str, field: str, value: Any, message: str
) -> None:
    entry = get_algorithm(algorithm)
    with pytest.raises(UsageError, match=f"{algorithm}: {message}"):
        entry.make_config({field: value})


@pytest.mark.parametrize(
    ("algorithm", "field"), [("ppo", "max_grad_norm"), ("gppo", "max_grad_norm")]
)
def test_null_still_turns_an_option_off(algorithm: str, field: str) -> None:
    assert getattr(get_algorithm(algorithm).make_config({field: None}), field) is None


def test_a_seed_beyond_32_bits_is_refused_at_load(tmp_path: Any) -> None:
    from gppo.spec import StudyFileError, load_study

    path = tmp_path / "study.yaml"
    path.write_text(
        "name: s\nseeds: [0, 4294967296]\nalgorithms: [{name: ppo}]\n"
        "environments: [{id: Pendulum-v1, steps: 100}]\n",
        encoding="utf-8",
    )
    with pytest.raises(StudyFileError, match="seeds"):
        load_study(path)


def test_a_tilde_in_an_output_path_is_the_home_folder(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--out ~/x`` (quoted, so that no shell expanded it) and ``output: ~/y`` go under the
    home folder, never into a folder literally named ``~``."""
    from gppo.cli import main
    from gppo.spec import load_study

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    argv = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "64"]
    argv += ["--num-envs", "1", "--eval-episodes", "1", "--set", "rollout_steps=64"]
    assert main([*argv, "--out", "~/run"]) == 0
    assert (tmp_path / "home" / "run" / "run.json").is_file()
    assert not (tmp_path / "~").exists()
    study = tmp_path / "study.yaml"
    study.write_text(
        "name: s\noutput: ~/studies/s\nseeds: 1\nalgorithms: [{name: ppo}]\n"
        "environments: [{id: Pendulum-v1, steps: 100}]\n",
        encoding="utf-8",
    )
    assert load_study(study).output == tmp_path / "home" / "studies" / "s"


@pytest.mark.parametrize("seed", ["-1", "4294967296", "x"])
def test_train_refuses_a_seed_it_cannot_use_in_one_line(
    seed: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from gppo.cli import main

    argv = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "64", "--seed", seed]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--seed" in err[-1]
