"""One run, the same for every caller: train, evaluate, save resumable states, report.

A study cell, each seed of a tuning trial and ``gppo-study train`` are one thing: a resolved run
(:class:`RunPlan`: algorithm, resolved config, env, seed, budget, evaluation plan) that the
engine trains while its live agent is evaluated every ``evaluation.every`` env steps, whose
resumable training state is handed out on a schedule, and whose trained agent is evaluated at
the end on each evaluation variant. :func:`execute` does exactly that and reports everything
through callbacks (:class:`RunHooks`); the callers decide what to record (MLflow runs, Optuna
reports, files in a folder). Like the rest of the engine it imports no tracking or tuning
library.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gppo import arithmetic
from gppo.algorithms import Budget, Checkpointing, Progress, ProgressCallback, TrainResult
from gppo.algorithms.registry import (
    check_config,
    check_device,
    check_threads,
    get_algorithm,
    train_config,
)
from gppo.checkpoint import save_checkpoint
from gppo.choices import ActionMode
from gppo.envs.make import EnvSpec, check_env_id, make_env
from gppo.envs.perturbations import Perturbation
from gppo.envs.simulation import check_simulates
from gppo.errors import UsageError
from gppo.evaluation import EvalResult, evaluate

#: Offset between a run's training seed and its evaluation seeds: evaluation episodes never
#: reuse the training env's reset seeds. Every evaluation of every caller uses it.
EVAL_SEED_OFFSET = 10_000
#: Where a run's saved training state keeps the run core's own part (its evaluation schedule).
STATE_KEY = "run_core"


@dataclass(frozen=True)
class EvaluationPlan:
    """How a run is evaluated: ``episodes`` at the end on each of ``perturbations`` (in this
    order) and, every ``every`` env steps (never when ``None``), ``periodic_episodes`` on each
    during training. The final evaluation runs once per action mode of ``modes``
    (:data:`~gppo.choices.ActionMode`); the first, the headline mode, is also the periodic
    evaluations' and the grid's. At the end, also ``grid_episodes`` on each point of an
    evaluation ``grid`` (none when empty)."""

    perturbations: tuple[Perturbation, ...]
    episodes: int
    modes: tuple[ActionMode, ...] = ("mean",)
    every: int | None = None
    periodic_episodes: int = 1
    grid: tuple[Perturbation, ...] = ()
    grid_episodes: int = 0


@dataclass(frozen=True)
class RunPlan:
    """A resolved run: everything that decides what it computes.

    Attributes:
        algorithm: registry name (``ppo``).
        env: the training env (its ``num_envs`` is used as given, for evaluation too).
        seed: the one seed of the run (evaluations use ``seed + EVAL_SEED_OFFSET``).
        budget: env steps or episodes.
        evaluation: the periodic and final evaluations.
        config: the algorithm's frozen config dataclass, resolved once by whoever made the plan
            (``make_config``: defaults, then preset and overrides); nothing downstream
            rebuilds it.
        device, threads: where and on how many torch threads to train (see
            :func:`gppo.algorithms.registry.train_config`).
        arithmetic: the kernels the run computes with (:mod:`gppo.arithmetic`); the process
            that executes the run must already be in that mode (it is chosen before torch
            loads, so a run cannot switch it).
    """

    algorithm: str
    env: EnvSpec
    seed: int
    budget: Budget
    evaluation: EvaluationPlan
    config: Any
    device: str = "cpu"
    threads: int | None = 1
    arithmetic: arithmetic.Mode = "native"

    def eval_envs(self) -> list[EnvSpec]:
        """The env of each evaluation variant, in the plan's order."""
        return [self.env.with_perturbation(p) for p in self.evaluation.perturbations]

    def grid_envs(self) -> list[EnvSpec]:
        """The env of each evaluation grid point, in the plan's order (none without a grid)."""
        return [self.env.with_perturbation(p) for p in self.evaluation.grid]

    def check(self) -> None:
        """Refuse, before anything is trained or written, an unknown env id or algorithm, a bad
        hyperparameter, or a perturbation the env cannot take.

        Raises:
            UsageError: one line saying what is wrong.
        """
        arithmetic.check_supported(self.arithmetic)
        if self.arithmetic == "portable" and self.threads != 1:
            raise UsageError(
                f"arithmetic portable computes on one thread; {self.threads} threads asked for"
            )
        check_device(self.device)
        check_threads(self.threads)
        check_env_id(self.env.env_id)
        check_config(get_algorithm(self.algorithm), self.config)
        evaluation = self.evaluation
        for perturbation in {self.env.perturbation, *evaluation.perturbations, *evaluation.grid}:
            env = make_env(self.env.env_id, perturbation)
            try:
                check_simulates(env, f"{self.env.env_id}/{perturbation}")
            finally:
                env.close()


@dataclass(frozen=True)
class RunHooks:
    """What a run reports, as it happens (each hook optional; any may raise to stop the run,
    as a pruned trial does, and the exception propagates out of :func:`execute`).

    Attributes:
        progress: every training report (:class:`~gppo.algorithms.Progress`).
        periodic: a periodic evaluation: the report it was made at, and one result per
            evaluation variant in the plan's order.
    """

    progress: ProgressCallback | None = None
    periodic: Callable[[Progress, Sequence[EvalResult]], None] | None = None


@dataclass(frozen=True)
class RunOutput:
    """A finished run: its plan, the training result, the final evaluation in the
    headline mode (one result per evaluation variant, in the plan's order), the final
    evaluation in each further mode of the plan (by mode, likewise), the grid's (one per grid
    point, in the plan's order; empty without a grid) and what decided its kernels
    (:func:`gppo.arithmetic.describe`)."""

    plan: RunPlan
    result: TrainResult
    evaluations: list[EvalResult]
    grid_evaluations: list[EvalResult] = field(default_factory=list)
    arithmetic: dict[str, str] = field(default_factory=dict)
    mode_evaluations: dict[ActionMode, list[EvalResult]] = field(default_factory=dict)

    @property
    def config(self) -> Any:
        """The resolved config the run trained with (its plan's)."""
        return self.plan.config

    def save_checkpoint(self, path: str | Path) -> Path:
        """Write the trained run's checkpoint (:func:`gppo.checkpoint.save_checkpoint`)."""
        plan = self.plan
        return save_checkpoint(path, plan.algorithm, self.config, plan.env, plan.seed, self.result)


class EvaluationSchedule:
    """When a periodic evaluation is due: ``every`` env steps (never when ``None``), counted
    from the last one, and only on a report that carries an agent to evaluate."""

    def __init__(self, every: int | None, next_at: int | None = None) -> None:
        self.every = every
        self.next_at = (every or 0) if next_at is None else next_at

    def due(self, progress: Progress) -> bool:
        """Whether to evaluate on ``progress``; if so, the next evaluation is scheduled."""
        if not self.every or progress.agent is None or progress.env_steps < self.next_at:
            return False
        self.next_at = progress.env_steps + self.every
        return True


def _evaluate_all(
    plan: RunPlan,
    agent: Any,
    episodes: int,
    envs: Sequence[EnvSpec],
    mode: ActionMode | None = None,
) -> list[EvalResult]:
    """``episodes`` on each of ``envs`` in ``mode`` (default: the headline mode), every mode
    from the same evaluation seeds."""
    mode = mode or plan.evaluation.modes[0]
    return [evaluate(agent, env, episodes, mode, seed=plan.seed + EVAL_SEED_OFFSET) for env in envs]


def execute(
    plan: RunPlan, hooks: RunHooks | None = None, checkpointing: Checkpointing | None = None
) -> RunOutput:
    """Train ``plan``, evaluating it periodically and at the end; see the module docstring.

    Args:
        plan: the run.
        hooks: hear its progress and periodic evaluations.
        checkpointing: hands the resumable training state to ``checkpointing.save`` on its
            schedule and resumes from ``checkpointing.resume_from`` (a state saved by a run of
            the same plan). The state carries the evaluation schedule too, so a resumed run
            evaluates at the same steps as an uninterrupted one.

    Returns:
        The resolved config, the training result, the final evaluation and the grid's.

    Raises:
        UsageError: this process computes in another arithmetic than the plan's.
    """
    arithmetic.require(plan.arithmetic)
    hooks = hooks or RunHooks()
    resume_from = checkpointing.resume_from if checkpointing is not None else None
    saved = (resume_from or {}).get(STATE_KEY)
    schedule = EvaluationSchedule(
        plan.evaluation.every, None if saved is None else int(saved["eval_next_at"])
    )
    eval_envs = plan.eval_envs()

    def report(progress: Progress, /) -> None:
        if hooks.progress is not None:
            hooks.progress(progress)
        if schedule.due(progress):
            results = _evaluate_all(
                plan, progress.agent, plan.evaluation.periodic_episodes, eval_envs
            )
            if hooks.periodic is not None:
                hooks.periodic(progress, results)

    engine_checkpointing = None
    if checkpointing is not None:
        save = checkpointing.save

        def save_with_schedule(state: dict[str, Any]) -> None:
            assert save is not None  # only called when there is a save function
            state[STATE_KEY] = {"eval_next_at": schedule.next_at}
            save(state)

        engine_checkpointing = Checkpointing(
            save_with_schedule if save is not None else None,
            checkpointing.every_steps,
            checkpointing.every_seconds,
            resume_from,
        )
    result = train_config(
        plan.algorithm,
        plan.config,
        plan.env,
        plan.seed,
        plan.budget,
        report,
        plan.device,
        plan.threads,
        engine_checkpointing,
    )
    episodes = plan.evaluation.episodes
    evaluations = _evaluate_all(plan, result.agent, episodes, eval_envs)
    grid = _evaluate_all(plan, result.agent, plan.evaluation.grid_episodes, plan.grid_envs())
    others = {
        mode: _evaluate_all(plan, result.agent, episodes, eval_envs, mode)
        for mode in plan.evaluation.modes[1:]
    }
    return RunOutput(plan, result, evaluations, grid, arithmetic.describe(), others)
