"""Resumable training: a run killed after a checkpoint and resumed equals the uninterrupted run.

Each case trains in its own process (``tests/engine/resume_worker.py``): once uninterrupted, once
killed with SIGKILL at a random point after its first saved state and then resumed from that
state. The resumed run's progress reports, joined to the killed run's reports up to the state,
must equal the uninterrupted run's reports exactly (every metric, episode return and length),
and so must the final weights.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from processes import default_sigint, wait_until

from gppo.algorithms import Budget, Checkpointing, Progress, train
from gppo.checkpoint import load_training_state, save_training_state
from gppo.envs import EnvSpec
from gppo.errors import UsageError

#: End-to-end runs: listed first by tests/conftest.py, so that no long test is left for last.
pytestmark = pytest.mark.slow

WORKER = Path(__file__).with_name("resume_worker.py")
DEADLINE = 60.0  # seconds for a tiny run's process to get somewhere; the tests' limit is longer


def _run(case: str, out: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, str(WORKER), case, str(out), *extra],
        stderr=subprocess.PIPE,
    )


def _finish(proc: subprocess.Popen[bytes]) -> None:
    _, err = proc.communicate(timeout=DEADLINE * 2)
    assert proc.returncode == 0, err.decode()


def _history(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _wait_for(what: str, condition: Any, proc: subprocess.Popen[bytes]) -> None:
    """:func:`processes.wait_until` with this file's deadline; a run that never got there is
    killed (its pipes would otherwise keep it alive after the test)."""
    try:
        wait_until(condition, what, proc, DEADLINE, poll_s=0.02)
    except AssertionError:
        proc.kill()
        proc.communicate()
        raise


@pytest.mark.timeout(240)
@pytest.mark.parametrize("case", ["ppo", "gppo", "ddpg"])
def test_a_run_killed_after_a_checkpoint_and_resumed_equals_the_uninterrupted_run(
    case: str, tmp_path: Path
) -> None:
    full, killed = tmp_path / "full", tmp_path / "killed"
    _finish(_run(case, full))

    proc = _run(case, killed)
    state_file, history_file = killed / "state.pt", killed / "history.jsonl"
    _wait_for("a first saved state", state_file.exists, proc)
    # A random moment after it: once the run has reported 0-6 more times.
    lines_then = len(history_file.read_text().splitlines())
    more = random.Random(case).randint(0, 6)
    _wait_for(
        f"{more} more progress reports",
        lambda: len(history_file.read_text().splitlines()) >= lines_then + more,
        proc,
    )
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=DEADLINE)
    assert not (killed / "final.pt").exists(), "the run finished before it could be killed"

    saved_at = int(load_training_state(state_file)["env_steps"])
    before = [h for h in _history(history_file) if h["env_steps"] <= saved_at]
    history_file.rename(killed / "history_before_kill.jsonl")
    _finish(_run(case, killed, "--resume"))
    after = _history(history_file)

    expected = _history(full / "history.jsonl")
    assert 0 < saved_at < expected[-1]["env_steps"]
    assert after[0]["env_steps"] > saved_at
    assert before + after == expected
    ours, ref = torch.load(killed / "final.pt"), torch.load(full / "final.pt")
    assert ours["env_steps"] == ref["env_steps"]
    assert ours["returns"] == ref["returns"]
    _assert_same_weights(ours["modules"], ref["modules"])


def _assert_same_weights(ours: dict[str, Any], ref: dict[str, Any]) -> None:
    """Every tensor of every module's state dict equal, bit for bit."""
    assert ours.keys() == ref.keys()
    for name, params in ref.items():
        for key, tensor in params.items():
            assert torch.equal(ours[name][key], tensor), f"{name}.{key}"


def _tiny_ppo(env_id: str = "InvertedPendulum-v5", **kwargs: Any) -> tuple[Any, Any]:
    return train(
        "ppo",
        EnvSpec(env_id, num_envs=2),
        3,
        Budget(1024),
        {"rollout_steps": 32, "hidden": [8]},
        **kwargs,
    )


def test_saving_states_does_not_change_the_run() -> None:
    states: list[int] = []

    def save(state: dict[str, Any]) -> None:
        states.append(int(state["env_steps"]))

    _, plain = _tiny_ppo()
    _, saving = _tiny_ppo(checkpointing=Checkpointing(save, every_steps=128, every_seconds=None))
    assert states == list(range(128, 1024, 128))  # every 2 iterations of 64 steps; not the end
    assert saving.episode_returns == plain.episode_returns
    for a, b in zip(saving.agent.policy.parameters(), plain.agent.policy.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "Humanoid-v5"])
def test_a_state_resumes_in_process_too(env_id: str, tmp_path: Path) -> None:
    """The same equality without processes: resume from the second state of a run. Humanoid-v5
    reads derived MuJoCo quantities (its centre of mass before a step, cinert and cvel in the
    observation), which only a copy of the whole mjData carries over."""
    saved: list[Path] = []

    def save(state: dict[str, Any]) -> None:
        saved.append(save_training_state(tmp_path / f"s{len(saved)}.pt", state))

    reports: list[tuple[int, dict[str, float]]] = []

    def callback(p: Progress) -> None:
        reports.append((p.env_steps, {k: v for k, v in p.metrics.items() if k != "sps"}))

    _, full = _tiny_ppo(
        env_id,
        callback=callback,
        checkpointing=Checkpointing(save, every_steps=256, every_seconds=None),
    )
    state = load_training_state(saved[1])
    resumed_reports: list[tuple[int, dict[str, float]]] = []

    def callback2(p: Progress) -> None:
        resumed_reports.append((p.env_steps, {k: v for k, v in p.metrics.items() if k != "sps"}))

    _, resumed = _tiny_ppo(
        env_id, callback=callback2, checkpointing=Checkpointing(resume_from=state)
    )

    def timeless(r: list[tuple[int, dict[str, float]]]) -> list[Any]:
        return [(s, {k: v for k, v in m.items() if "time/" not in k}) for s, m in r]

    assert timeless(resumed_reports) == timeless([r for r in reports if r[0] > 512])
    assert resumed.episode_returns == full.episode_returns
    assert resumed.episodes == full.episodes


@pytest.mark.parametrize(
    ("seed", "hidden", "message"),
    [(3, [16], "another config"), (4, [8], "seed")],
    ids=["config", "seed"],
)
def test_a_state_of_another_run_is_refused(seed: int, hidden: list[int], message: str) -> None:
    states: list[dict[str, Any]] = []
    _tiny_ppo(checkpointing=Checkpointing(states.append, every_steps=512, every_seconds=None))
    with pytest.raises(UsageError, match=message):
        train(
            "ppo",
            EnvSpec("InvertedPendulum-v5", num_envs=2),
            seed,
            Budget(1024),
            {"rollout_steps": 32, "hidden": hidden},
            checkpointing=Checkpointing(resume_from=states[0]),
        )


def test_async_vector_envs_cannot_be_checkpointed() -> None:
    with pytest.raises(UsageError, match="synchronous vector env"):
        train(
            "ppo",
            EnvSpec("InvertedPendulum-v5", num_envs=2, vectorization="async"),
            0,
            Budget(256),
            {"rollout_steps": 32, "hidden": [8]},
            checkpointing=Checkpointing(lambda s: None, every_steps=64, every_seconds=None),
        )


HAMMER = """
import sys, torch
from gppo.checkpoint import save_training_state
path = sys.argv[1]
for i in range(10**9):
    save_training_state(path, {"i": i, "payload": torch.full((1 << 18,), float(i))})
    print(i, flush=True)
"""


@pytest.mark.timeout(240)
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_a_kill_during_a_state_write_leaves_the_previous_state_usable(
    sig: signal.Signals, tmp_path: Path
) -> None:
    """A process that does nothing but write 1 MB states, stopped at random points mid-stream:
    the file always loads, whole (its payload matches its counter)."""
    path = tmp_path / "state.pt"
    rng = random.Random(int(sig))
    for _ in range(3):
        proc = subprocess.Popen(
            [sys.executable, "-c", HAMMER, str(path)],
            stdout=subprocess.PIPE,
            text=True,
            preexec_fn=default_sigint,
        )
        assert proc.stdout is not None
        try:
            for _ in range(rng.randint(1, 6)):  # some writes done; the kill lands in a later one
                assert proc.stdout.readline(), "the writer stopped"
            proc.send_signal(sig)
            proc.communicate(timeout=DEADLINE)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        state = load_training_state(path)
        assert torch.equal(state["payload"], torch.full((1 << 18,), float(state["i"])))
    # A half-written temporary file of the last kill may remain; the next save removes it.
    assert len([p for p in tmp_path.iterdir() if p.name != "state.pt"]) <= 1


TRAIN = [
    "--algo", "ppo", "--env", "Hopper-v5", "--steps", "4096", "--num-envs", "2",
    "--set", "rollout_steps=64", "--set", "hidden=[16, 16]", "--checkpoint-every", "512",
    "--eval-episodes", "3", "--eval-perturb", "nominal", "--eval-perturb", "gravity=0.5",
]  # fmt: skip


def _cli(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "gppo.cli", "train", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


@pytest.mark.timeout(240)
def test_train_killed_then_resumed_writes_what_an_uninterrupted_train_writes(
    tmp_path: Path,
) -> None:
    full, killed = tmp_path / "full", tmp_path / "killed"
    _finish(_cli(*TRAIN, "--out", str(full)))
    proc = _cli(*TRAIN, "--out", str(killed))
    state = killed / "state.pt"
    threshold = random.Random(7).randrange(1024, 2560, 128)

    def saved_beyond() -> bool:
        try:
            return bool(state.exists() and load_training_state(state)["env_steps"] >= threshold)
        except (OSError, UsageError):  # replaced while read
            return False

    _wait_for(f"a state saved at {threshold}+ env steps", saved_beyond, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=DEADLINE)
    assert not (killed / "run.json").exists(), "the run finished before it could be killed"
    _finish(_cli("--resume", str(killed)))
    for name in ("evaluation.csv", "training_episodes.csv", "run.json"):
        assert (killed / name).read_text() == (full / name).read_text(), name
    assert not state.exists()  # finished: the final checkpoint is the result
    _assert_same_weights(
        torch.load(killed / "checkpoint.pt", weights_only=True)["modules"],
        torch.load(full / "checkpoint.pt", weights_only=True)["modules"],
    )


def test_resume_refuses_a_folder_without_a_train_run(tmp_path: Path) -> None:
    proc = _cli("--resume", str(tmp_path))
    _, err = proc.communicate(timeout=DEADLINE)
    assert proc.returncode == 2
    assert "train_args.json" in err.decode()
    assert len(err.decode().strip().splitlines()) == 1


@pytest.mark.timeout(240)
def test_resume_of_a_state_cut_in_half_is_one_line(tmp_path: Path) -> None:
    """A state file damaged from outside (the writes are atomic): ``--resume`` names the file
    and the way out in one line, exit 2, and leaves the folder as it was."""
    killed = tmp_path / "killed"
    proc = _cli(*TRAIN, "--out", str(killed))
    state = killed / "state.pt"
    _wait_for("a first saved state", state.exists, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=DEADLINE)
    whole = state.read_bytes()
    state.write_bytes(whole[: len(whole) // 2])
    before = {p.name: p.read_bytes() for p in killed.iterdir()}
    resumed = _cli("--resume", str(killed))
    _, err = resumed.communicate(timeout=DEADLINE)
    lines = err.decode().strip().splitlines()
    assert resumed.returncode == 2, err.decode()
    assert len(lines) == 1, err.decode()
    assert f"the training state {state} is damaged and cannot be read" in lines[0]
    assert "--force" in lines[0]
    assert {p.name: p.read_bytes() for p in killed.iterdir()} == before
