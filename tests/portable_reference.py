"""The portable reference record: small runs of PPO, GPPO and DDPG in portable arithmetic, each
through ``gppo-study train --arithmetic portable``, reduced to what a second machine must
reproduce to the last bit: every training episode's return and length, every final
evaluation return, and a sha256 of each saved tensor of the trained networks, beside the
resolved config (so that a changed default reads as such, not as a change of arithmetic).

``reports/portable/reference.json`` holds one such record, with the CPU it was made on and the
commit; ``tests/engine/test_portable_reference.py`` makes a fresh one and compares. Written
anew with::

    python tests/portable_reference.py reports/portable/reference.json

(from the repository root, in a clean work tree: the record names its commit).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gppo.algorithms.catalogue import hashed_config

#: The runs of the record: algorithm -> ``gppo-study train`` options. A few thousand Hopper-v5
#: steps each, large enough that every algorithm updates its networks many times (DDPG's
#: random-action phase shortened to let it), small enough for the test suite.
RUNS: Mapping[str, Sequence[str]] = {
    "ppo": ("--env", "Hopper-v5", "--steps", "4096"),
    "gppo": (
        "--env", "Hopper-v5", "--steps", "2048",
        "--set", "rollout_steps=128", "--set", "num_inducing=32",
    ),
    "ddpg": (
        "--env", "Hopper-v5", "--steps", "2500",
        "--set", "start_steps=1000", "--set", "update_after=1000",
    ),
}  # fmt: skip
SEED = 3
EVAL_EPISODES = 3


def _floats(path: Path, column: str) -> list[str]:
    """A CSV column's values as exact hex floats (``float.hex``: no rounding in the record)."""
    with path.open(newline="") as f:
        return [float(row[column]).hex() for row in csv.DictReader(f)]


def _tensor_hashes(checkpoint: Path) -> dict[str, str]:
    """sha256 of every tensor of every saved network, by ``<network>/<parameter>``."""
    import torch

    payload = torch.load(checkpoint, map_location="cpu", weights_only=True)
    return {
        f"{net}/{name}": hashlib.sha256(t.detach().contiguous().numpy().tobytes()).hexdigest()
        for net, state in sorted(payload["modules"].items())
        for name, t in sorted(state.items())
    }


def train_one(
    algorithm: str,
    out: Path,
    env: Mapping[str, str] | None = None,
    mode: str = "portable",
) -> dict[str, Any]:
    """Run one of :data:`RUNS` in arithmetic ``mode`` into ``out``, in a process started with
    ``env`` (default: this one's); its record."""
    command = [
        sys.executable, "-m", "gppo.cli", "train", "--algo", algorithm, *RUNS[algorithm],
        "--seed", str(SEED), "--eval-episodes", str(EVAL_EPISODES), "--checkpoint-every", "0",
        "--arithmetic", mode, "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(
        command, env=dict(os.environ if env is None else env), capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stderr[-3000:]}")
    run = json.loads((out / "run.json").read_text())
    episodes = out / "training_episodes.csv"
    return {
        "arithmetic": run["arithmetic"],
        "config": run["config"],
        "episode_returns": _floats(episodes, "return"),
        "episode_lengths": [int(float.fromhex(n)) for n in _floats(episodes, "length")],
        "evaluation_returns": _floats(out / "evaluation.csv", "return"),
        "tensors": _tensor_hashes(out / "checkpoint.pt"),
    }


def make_record(folder: Path, env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Every run of :data:`RUNS`, trained under ``folder``, by algorithm."""
    return {name: train_one(name, folder / name, env) for name in RUNS}


def _shown(value: str | int) -> str:
    return repr(float.fromhex(value)) if isinstance(value, str) else str(value)


def first_difference(fresh: Mapping[str, Any], reference: Mapping[str, Any]) -> str | None:
    """Where two records part, run by run: the first differing training episode, evaluation
    episode and tensor of each run that differs; ``None`` when they are identical."""
    parts = []
    for name in reference:
        a, b = fresh[name], reference[name]
        # Compared as a run's hash covers them: an option added since the record, at the value
        # that computes as the record did, leaves it valid (registry.hashed_config).
        ca = hashed_config(name, a["config"]) if "config" in a else {}
        cb = hashed_config(name, b["config"]) if "config" in b else {}
        if "config" in b and ca != cb:
            keys = sorted(k for k in {*ca, *cb} if ca.get(k) != cb.get(k))
            changed = ", ".join(f"{k} {cb.get(k)!r} -> {ca.get(k)!r}" for k in keys)
            parts.append(f"{name}: the run's config changed ({changed}): make a new record")
            continue
        for key, what in (
            ("episode_returns", "training episode"),
            ("episode_lengths", "training episode length"),
            ("evaluation_returns", "evaluation episode"),
        ):
            for i, (x, y) in enumerate(zip(a[key], b[key], strict=False)):
                if x != y:
                    parts.append(f"{name}: {what} {i}: {_shown(x)} (reference {_shown(y)})")
                    break
            else:
                if len(a[key]) != len(b[key]):
                    parts.append(f"{name}: {len(a[key])} {what}s (reference {len(b[key])})")
        differing = [t for t in b["tensors"] if a["tensors"].get(t) != b["tensors"][t]]
        if differing or a["tensors"].keys() != b["tensors"].keys():
            parts.append(
                f"{name}: {len(differing)} of {len(b['tensors'])} tensors differ, first "
                f"{differing[0] if differing else '(the tensor names differ)'}"
            )
    return "; ".join(parts) or None


def cpu_kind() -> dict[str, str]:
    """The CPU a record is made on: model name and the instruction-set flags that matter."""
    from gppo import arithmetic

    flags = arithmetic.cpu_flags()
    return {
        "model": arithmetic.cpu_model(),
        "flags": " ".join(f for f in arithmetic.RECORDED_FLAGS if f in flags),
    }


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=True).stdout


def main(argv: Sequence[str]) -> int:
    """Write a new reference record to ``argv[0]`` (refused in a dirty work tree)."""
    if len(argv) != 1:
        print(__doc__)
        return 2
    if _git("status", "--porcelain", "--untracked-files=no").strip():
        print("the work tree has uncommitted changes: commit first (the record names its commit)")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        runs = make_record(Path(tmp))
    record = {
        "commit": _git("rev-parse", "HEAD").strip(),
        "cpu": cpu_kind(),
        "runs": {name: list(options) for name, options in RUNS.items()},
        "seed": SEED,
        "records": runs,
    }
    Path(argv[0]).parent.mkdir(parents=True, exist_ok=True)
    Path(argv[0]).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    print(f"wrote {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
