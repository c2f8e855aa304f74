"""What every algorithm does after an update (PPO, GPPO) or a report interval (DDPG).

The episodes finished since the last report are drained into the run's record, the callback gets
a :class:`~gppo.algorithms.progress.Progress`, a failing run is ended (the GPPO authors' rule,
``gppo.algorithms.failing_stop``), and the resumable training state is saved when due. Written
once here so that the three training loops cannot drift apart in what a report holds or when a
checkpoint is taken; :func:`report_update` adds what the two on-policy loops report of every
update (its timings and the run's throughput).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from gppo.agent import Agent
from gppo.algorithms.budget import Budget
from gppo.algorithms.failing_stop import FailingRunStop
from gppo.algorithms.progress import Progress, ProgressCallback
from gppo.algorithms.training_state import Checkpointer, EnvRun


def report_and_checkpoint(
    run: EnvRun,
    metrics: Mapping[str, float],
    callback: ProgressCallback | None,
    agent: Agent,
    checkpointer: Checkpointer,
    finished: bool,
    failing: FailingRunStop | None = None,
) -> bool:
    """Report, then end a failing run or save the training state if due; whether the run ends.

    Args:
        run: the run's env side; its finished episodes move from the tracker to
            ``run.returns`` and ``run.lengths``.
        metrics: the update's (or interval's) scalars, reported as they are.
        agent: the current agent, for callbacks that evaluate.
        finished: the budget is spent: no checkpoint is saved (the run is about to end).
        failing: the failing-run rule, checked on the returns finished by now against the
            count at the last report (``None``: never).

    Returns:
        ``True`` when ``failing`` ends the run here (its state is then not saved).
    """
    episodes_before = len(run.returns)
    returns, lengths, steps = run.tracker.drain()
    run.returns.extend(returns)
    run.lengths.extend(lengths)
    if callback is not None:
        callback(
            Progress(run.env_steps, run.tracker.count, returns, lengths, steps, metrics, agent)
        )
    if failing is not None and failing.stops(run.returns, episodes_before):
        return True
    if not finished:
        checkpointer.maybe_save(run.env_steps)
    return False


def report_update(
    run: EnvRun,
    budget: Budget,
    metrics: dict[str, float],
    rollout_start: float,
    update_start: float,
    callback: ProgressCallback | None,
    agent: Agent,
    checkpointer: Checkpointer,
    failing: FailingRunStop | None,
) -> bool:
    """PPO's and GPPO's step after an update: :func:`report_and_checkpoint`, the run finished
    when ``budget`` is spent; whether the run ends.

    ``metrics`` (the update's) gains ``time/rollout_s`` (``rollout_start`` to ``update_start``,
    ``time.perf_counter`` seconds), ``time/update_s`` (``update_start`` to now) and ``sps``
    (``run.sps``).
    """
    metrics["time/rollout_s"] = update_start - rollout_start
    metrics["time/update_s"] = time.perf_counter() - update_start
    metrics["sps"] = run.sps
    finished = budget.done(run.env_steps, run.tracker.count)
    return report_and_checkpoint(run, metrics, callback, agent, checkpointer, finished, failing)
