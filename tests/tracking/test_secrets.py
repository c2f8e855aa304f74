"""A password given in a URI never reaches a message, a file or a tag: every command that takes
a URI (a study's ``tracking``, ``report --store``, ``tune --storage``) is given one with a
password, at an address that cannot answer, and neither its output nor anything it writes holds
the password."""

from __future__ import annotations

from pathlib import Path

import pytest

from gppo.cli import main
from gppo.tracking.tags import tuning_tags
from gppo.uris import redact

SECRET = "s3cret-pw"

STUDY = """\
name: secrets
seeds: 1
algorithms: [{{name: ppo, overrides: {{rollout_steps: 32, hidden: [4]}}}}]
environments: [{{id: Pendulum-v1, steps: 64}}]
evaluation: {{episodes: 1}}
{tracking}
tuning:
  algorithm: ppo
  env: Pendulum-v1
  trials: 1
  seeds: [0]
  steps: 64
  space:
    policy_lr: {{type: float, low: 0.0001, high: 0.001, log: true}}
"""


def test_redact_hides_the_password_of_every_uri_in_a_text() -> None:
    text = "mysql://ann:pw1@db:3306/x and postgresql+psycopg://bob:p%40ss@h/y, http://h:5000/"
    assert redact(text) == (
        "mysql://ann:***@db:3306/x and postgresql+psycopg://bob:***@h/y, http://h:5000/"
    )
    assert redact("sqlite:////tmp/a.db") == "sqlite:////tmp/a.db"


def test_the_tuning_tag_keeps_the_storage_without_its_password() -> None:
    tags = tuning_tags("s", f"postgresql://u:{SECRET}@h/db", "ppo", "Pendulum-v1", {})
    assert SECRET not in "".join(tags.values())
    assert "postgresql://u:***@h/db" in tags.values()


@pytest.mark.parametrize(
    ("command", "tracking"),
    [
        (["run"], f"tracking: mysql://ann:{SECRET}@127.0.0.1:9/mlflow"),
        (["status"], f"tracking: postgresql://ann:{SECRET}@127.0.0.1:9/mlflow"),
        (["report", "--quick"], f"tracking: http://ann:{SECRET}@127.0.0.1:9"),
        (["report", "--quick", "--store", f"mysql://ann:{SECRET}@127.0.0.1:9/m"], ""),
        (["tune", "--storage", f"postgresql://ann:{SECRET}@127.0.0.1:9/optuna"], ""),
        (["plan"], f"tracking: mysql://ann:{SECRET}@127.0.0.1:9/mlflow"),
    ],
)
def test_no_command_shows_or_writes_a_password_from_a_uri(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    command: list[str],
    tracking: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    study = tmp_path / "study.yaml"
    study.write_text(STUDY.format(tracking=tracking), encoding="utf-8")
    code = main([command[0], str(study), *command[1:]])
    out, err = capsys.readouterr()
    assert SECRET not in out + err, out + err
    if command[0] != "plan":  # plan reads no store
        assert code == 2, out + err
        assert "***" in err or "127.0.0.1" in err, err
    for path in tmp_path.rglob("*"):
        if path.is_file() and path != study:  # the study file holds it, as the user wrote it
            assert SECRET.encode() not in path.read_bytes(), path
