"""``preset: authors``: GPPO and PPO resolved, per environment, to what the GPPO paper's code
ran (matthjs/gppo at e0e20fb: conf/agent/gppo_<env>.yaml, conf/agent/sb_ppo_<env>.yaml, their
GP code and Stable-Baselines3's PPO), overridable on top, refused where it has no values."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gppo.algorithms import get_algorithm
from gppo.algorithms.presets import preset_overrides
from gppo.errors import UsageError
from gppo.spec import StudyFileError, expand, load_study

#: Every field of each resolved config, written out from the authors' files (not from the
#: preset's own table), so a changed or missing value fails here.
#: Their loop's early stop, for every agent: at each 3000th episode, the last 50 below 50.
FAILING_STOP = {"stop_failing_every": 3000, "stop_failing_window": 50, "stop_failing_below": 50.0}
GPPO_AUTHORS_COMMON: dict[str, Any] = FAILING_STOP | {
    "kl_stop": "minibatch",  # SB3's rule: a minibatch above 1.5 x target_kl ends the update
    "beta": 0.5,
    "architecture": "shared_trunk",  # one DSPP: trunk obs -> act_dim, two heads
    "policy_hidden": None,
    "value_hidden": None,
    "num_inducing": 128,
    "num_sigma_points": 8,
    "covariance": "mean_field",
    "jitter": 1e-4,
    "truncation": "terminate",
    "value_estimate": "sample",
    "kl_weight": "per_minibatch",
    "entropy": "sampled",
    "component_draw": "shared",
    "sample_noise": "latent",
    "policy_likelihood": "multitask",
    "linear_mean_init": "gpytorch",
    "action_handling": "raw",
    "normalize_advantages": True,
    "normalize_obs": True,
    "normalize_values": False,
    "adam_eps": 1e-8,
    "gradient_products": "float32",
}
GPPO_AUTHORS = {
    "Walker2d-v5": GPPO_AUTHORS_COMMON
    | {
        "rollout_steps": 286,
        "epochs": 9,
        "minibatch_size": 512,
        "gamma": 0.999,
        "gae_lambda": 0.9,
        "clip_eps": 0.15644749886590592,
        "target_kl": 0.01,
        "lr": 0.002543674478862713,
        "vf_coef": 0.5743893468627597,
        "ent_coef": 2.013788183789556e-06,
        "max_grad_norm": 0.6667994561740592,
    },
    "Humanoid-v5": GPPO_AUTHORS_COMMON
    | {
        "rollout_steps": 249,
        "epochs": 10,
        "minibatch_size": 256,
        "gamma": 0.95,
        "gae_lambda": 0.9,
        "clip_eps": 0.347822,
        "target_kl": None,
        "lr": 0.001949,
        "vf_coef": 0.918695,
        "ent_coef": 8.7e-05,
        "max_grad_norm": 0.869612,
    },
}
GPPO_AUTHORS |= {  # Walker2d's values, without the KL stop
    env: GPPO_AUTHORS["Walker2d-v5"] | {"target_kl": None}
    for env in ("Hopper-v5", "HalfCheetah-v5", "Ant-v5")
}
PPO_AUTHORS_COMMON: dict[str, Any] = FAILING_STOP | {
    "target_kl": None,
    "kl_stop": "rollout",  # no KL stop at all: the rule never applies
    "hidden": (64, 64),
    "activation": "tanh",
    "log_std_init": 0.0,
    "normalize_advantages": True,
    "advantage_scope": "minibatch",
    "normalize_obs": True,
    "normalize_values": False,
    "adam_eps": 1e-5,
    "action_handling": "clipped",
}
PPO_AUTHORS = {
    "Walker2d-v5": PPO_AUTHORS_COMMON
    | {
        "rollout_steps": 256,
        "epochs": 20,
        "minibatch_size": 512,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_eps": 0.1,
        "policy_lr": 5.05041e-05,
        "value_lr": 5.05041e-05,
        "vf_coef": 2 * 0.871923,  # SB3's MSE is twice our half-MSE
        "ent_coef": 0.000585045,
        "max_grad_norm": 1.0,
    },
    "Humanoid-v5": PPO_AUTHORS_COMMON
    | {
        "rollout_steps": 256,
        "epochs": 5,
        "minibatch_size": 256,
        "gamma": 0.95,
        "gae_lambda": 0.9,
        "clip_eps": 0.3,
        "policy_lr": 3.56987e-05,
        "value_lr": 3.56987e-05,
        "vf_coef": 2 * 0.431892,
        "ent_coef": 0.00238306,
        "max_grad_norm": 2.0,
    },
    "Hopper-v5": PPO_AUTHORS_COMMON
    | {
        "rollout_steps": 512,
        "epochs": 5,
        "minibatch_size": 32,
        "gamma": 0.999,
        "gae_lambda": 0.99,
        "clip_eps": 0.2,
        "policy_lr": 9.80828e-05,
        "value_lr": 9.80828e-05,
        "vf_coef": 2 * 0.835671,
        "ent_coef": 0.00229519,
        "max_grad_norm": 0.7,
    },
    "HalfCheetah-v5": PPO_AUTHORS_COMMON
    | {
        "rollout_steps": 512,
        "epochs": 20,
        "minibatch_size": 64,
        "gamma": 0.98,
        "gae_lambda": 0.92,
        "clip_eps": 0.1,
        "policy_lr": 2.0633e-05,
        "value_lr": 2.0633e-05,
        "vf_coef": 2 * 0.58096,
        "ent_coef": 0.000401762,
        "max_grad_norm": 0.8,
    },
    "Ant-v5": PPO_AUTHORS_COMMON
    | {
        "rollout_steps": 512,
        "epochs": 10,
        "minibatch_size": 32,
        "gamma": 0.98,
        "gae_lambda": 0.8,
        "clip_eps": 0.1,
        "policy_lr": 1.90609e-05,
        "value_lr": 1.90609e-05,
        "vf_coef": 2 * 0.677239,
        "ent_coef": 4.9646e-07,
        "max_grad_norm": 0.6,
    },
}


@pytest.mark.parametrize(
    ("algorithm", "env_id", "expected"),
    [
        (a, e, table[e])
        for a, table in (("gppo", GPPO_AUTHORS), ("ppo", PPO_AUTHORS))
        for e in table
    ],
)
def test_the_authors_preset_resolves_every_field(
    algorithm: str, env_id: str, expected: dict[str, Any]
) -> None:
    config = get_algorithm(algorithm).make_config(preset_overrides("authors", algorithm, env_id))
    assert dataclasses.asdict(config) == expected


def test_a_preset_refuses_an_env_it_has_no_values_for_naming_those_it_has() -> None:
    with pytest.raises(
        UsageError, match=r"no gppo settings for Pendulum-v1 \(it covers .*Walker2d"
    ):
        preset_overrides("authors", "gppo", "Pendulum-v1")
    with pytest.raises(UsageError, match=r"has no ddpg"):
        preset_overrides("authors", "ddpg", "Walker2d-v5")
    with pytest.raises(UsageError, match=r"unknown preset 'paper' \(known: authors\)"):
        preset_overrides("paper", "gppo", "Walker2d-v5")


STUDY = """\
name: presets
seeds: 1
algorithms:
  - name: gppo
    preset: authors
    overrides: {epochs: 3}
    env_overrides:
      Humanoid-v5: {lr: 0.001}
  - {name: ppo, preset: authors}
  - {name: ppo, label: ppo-ours}
environments:
  - {id: Walker2d-v5, steps: 1000}
  - {id: Humanoid-v5, steps: 1000}
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_study_resolves_preset_then_overrides_then_env_overrides(tmp_path: Path) -> None:
    runs = {(r.shown, r.env_id): r for r in expand(load_study(_write(tmp_path, STUDY))).runs}
    walker, humanoid = runs["gppo", "Walker2d-v5"], runs["gppo", "Humanoid-v5"]
    assert walker.config_fields() == GPPO_AUTHORS["Walker2d-v5"] | {"epochs": 3}
    assert humanoid.config_fields() == GPPO_AUTHORS["Humanoid-v5"] | {"epochs": 3, "lr": 0.001}
    assert runs["ppo", "Humanoid-v5"].config_fields() == PPO_AUTHORS["Humanoid-v5"]
    assert runs["ppo-ours", "Walker2d-v5"].config == get_algorithm("ppo").make_config()
    assert walker.config_hash != runs["gppo", "Humanoid-v5"].config_hash


@pytest.mark.parametrize(
    ("old", "new", "field", "part"),
    [
        pytest.param("  - {id: Humanoid-v5, steps: 1000}\n",
                     "  - {id: Humanoid-v5, steps: 1000}\n  - {id: Swimmer-v5, steps: 1000}\n",
                     "algorithms.0.preset", "no gppo settings for Swimmer-v5",
                     id="env-not-covered"),
        pytest.param("{name: ppo, preset: authors}", "{name: ppo, preset: paper}",
                     "algorithms.1.preset", "unknown preset 'paper'", id="unknown-preset"),
        pytest.param("overrides: {epochs: 3}", "overrides: {epochs: 0}",
                     "algorithms.0.overrides", "epochs must be positive", id="bad-override"),
    ],
)  # fmt: skip
def test_a_bad_preset_is_one_line_naming_its_field(
    tmp_path: Path, old: str, new: str, field: str, part: str
) -> None:
    assert STUDY.count(old) == 1
    with pytest.raises(StudyFileError) as info:
        load_study(_write(tmp_path, STUDY.replace(old, new)))
    assert f"{field}" in str(info.value)
    assert part in str(info.value)
    assert "\n" not in str(info.value)


def test_train_with_the_preset_records_every_resolved_value(tmp_path: Path) -> None:
    out = tmp_path / "run"
    command = [sys.executable, "-m", "gppo.cli", "train", "--algo", "ppo", "--env", "Walker2d-v5"]
    command += ["--preset", "authors", "--set", "epochs=2", "--steps", "512"]
    command += ["--num-envs", "2", "--eval-episodes", "1", "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    config = json.loads((out / "run.json").read_text(encoding="utf-8"))["config"]
    expected = PPO_AUTHORS["Walker2d-v5"] | {"epochs": 2}
    assert config == json.loads(json.dumps(expected))  # tuples as lists, as JSON has them
    refused = subprocess.run(
        [*command[:7], "Swimmer-v5", "--preset", "authors", "--steps", "8", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert refused.returncode == 2
    assert "preset 'authors' has no ppo settings for Swimmer-v5" in refused.stderr
