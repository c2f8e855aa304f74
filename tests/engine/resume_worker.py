"""A training run for the resume tests, as its own process
(``python tests/engine/resume_worker.py``).

    resume_worker.py CASE OUT_DIR [--resume]

Trains the named case (``tests/engine/test_resume.py``'s ``CASES``) with a training state saved to
``OUT_DIR/state.pt`` every few iterations, appending one JSON line per progress report to
``OUT_DIR/history.jsonl`` (flushed as it goes, so a killed run leaves what it reported), and at
the end writes the final weights to ``OUT_DIR/final.pt``. With ``--resume`` it starts from
``OUT_DIR/state.pt``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import torch

from gppo.algorithms import Budget, Checkpointing, Progress, train
from gppo.checkpoint import load_training_state, save_training_state
from gppo.envs import EnvSpec

#: name -> (algorithm, env id, num_envs, steps, overrides, checkpoint every env steps)
CASES: dict[str, tuple[str, str, int, int, dict[str, Any], int]] = {
    "ppo": ("ppo", "Hopper-v5", 2, 3072, {"rollout_steps": 64, "hidden": [16, 16]}, 512),
    "gppo": (
        "gppo",
        "InvertedPendulum-v5",
        2,
        2048,
        {"rollout_steps": 64, "num_inducing": 8, "num_sigma_points": 3, "minibatch_size": 64},
        256,
    ),
    "ddpg": (
        "ddpg",
        "Pendulum-v1",
        1,
        2000,
        {
            "hidden": [16, 16],
            "start_steps": 200,
            "update_after": 200,
            "report_every": 100,
            "batch_size": 32,
        },
        300,
    ),
}


def record(progress: Progress) -> dict[str, Any]:
    """What a progress report says, minus wall-clock figures (``sps``, ``time/...``)."""
    return {
        "env_steps": progress.env_steps,
        "episodes": progress.episodes,
        "returns": list(progress.episode_returns),
        "lengths": list(progress.episode_lengths),
        "metrics": {
            k: v for k, v in sorted(progress.metrics.items()) if k != "sps" and "time/" not in k
        },
    }


def main() -> None:
    case, out = sys.argv[1], Path(sys.argv[2])
    resume = "--resume" in sys.argv[3:]
    algorithm, env_id, num_envs, steps, overrides, every = CASES[case]
    out.mkdir(parents=True, exist_ok=True)
    history = (out / "history.jsonl").open("a")

    def callback(progress: Progress) -> None:
        history.write(json.dumps(record(progress)) + "\n")
        history.flush()

    checkpointing = Checkpointing(
        save=lambda state: save_training_state(out / "state.pt", state),
        every_steps=every,
        every_seconds=None,
        resume_from=load_training_state(out / "state.pt") if resume else None,
    )
    _, result = train(
        algorithm,
        EnvSpec(env_id, num_envs=num_envs),
        0,
        Budget(steps),
        overrides,
        callback,
        checkpointing=checkpointing,
    )
    final = {name: m.state_dict() for name, m in result.modules.items()}
    torch.save(
        {"modules": final, "returns": result.episode_returns, "env_steps": result.env_steps},
        out / "final.pt",
    )


if __name__ == "__main__":
    main()
