"""Published results to set beside a study's own: the GPPO paper's tables, our cells beside
them, what that comparison says and the report's section on it.

Cardenas-Cartagena and van der Lende, "Deep Gaussian Process Proximal Policy Optimization",
arXiv 2511.18214 (Nov 2025): Walker2d-v5 for 10,000 episodes and Humanoid-v5 for 15,000, 3 seeds;
a final IQM return with a 95% bootstrap CI (from only 100 bootstrap resamples), and an
evaluation of 100 episodes as mean +/- std. Our numbers beside theirs are computed the way
:mod:`gppo.analysis.summary` says, which is not necessarily their protocol: the report's text
states the differences.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from gppo.analysis.document import Section
from gppo.analysis.formatting import EMPTY, interval, plus_minus
from gppo.analysis.settings import Settings
from gppo.analysis.tables import Table


@dataclass(frozen=True)
class PublishedCell:
    """One algorithm on one environment as a paper reports it."""

    env: str
    algorithm: str
    episodes: int  # training budget, episodes
    seeds: int
    iqm: float  # final IQM return
    low: float  # its 95% CI
    high: float
    eval_mean: float  # evaluation return over eval_episodes episodes
    eval_std: float
    eval_episodes: int


@dataclass(frozen=True)
class Reference:
    """A publication's cells and how they were computed."""

    name: str
    citation: str
    bootstrap_reps: int
    cells: tuple[PublishedCell, ...]


PAPER = Reference(
    name="paper",
    citation=(
        "Cardenas-Cartagena and van der Lende, Deep Gaussian Process Proximal Policy "
        "Optimization, arXiv 2511.18214 (2025)"
    ),
    bootstrap_reps=100,
    cells=(
        PublishedCell("Walker2d-v5", "ppo", 10_000, 3, 742.16, 686.7, 1081.7, 654.8, 117.3, 100),
        PublishedCell(
            "Walker2d-v5", "gppo", 10_000, 3, 2525.06, 2155.2, 2904.0, 1611.4, 686.1, 100
        ),
        PublishedCell("Humanoid-v5", "ppo", 15_000, 3, 349.64, 321.4, 377.5, 300.4, 78.1, 100),
        PublishedCell("Humanoid-v5", "gppo", 15_000, 3, 248.43, 244.1, 252.6, 287.4, 20.9, 100),
    ),
)

#: ``--compare`` targets by name.
REFERENCES: Mapping[str, Reference] = {PAPER.name: PAPER}


def overlaps(reference: Reference, algorithms: tuple[str, ...], envs: tuple[str, ...]) -> bool:
    """Whether a study has any of the reference's (algorithm, environment) cells."""
    return any(c.algorithm in algorithms and c.env in envs for c in reference.cells)


def _ours(frame: pd.DataFrame, cell: PublishedCell) -> pd.Series | None:
    """Our row for a published cell: same algorithm and env, trained under nominal dynamics."""
    same_task = np.array(
        [t.env == cell.env and t.train_perturbation == "nominal" for t in frame["task"]], bool
    )
    rows = frame[(frame["algorithm"] == cell.algorithm).to_numpy() & same_task]
    return None if rows.empty else rows.iloc[0]


def triple(
    row: pd.Series | None, point: str, bounds: str | None = None
) -> tuple[float, float, float]:
    """``(point, low, high)`` of an estimate in a row: the columns ``point``, ``{bounds}low``
    and ``{bounds}high`` (``bounds`` default ``{point}_``); NaN without a row."""
    if row is None:
        return (float("nan"),) * 3
    prefix = f"{point}_" if bounds is None else bounds
    return float(row[point]), float(row[f"{prefix}low"]), float(row[f"{prefix}high"])


def comparison_table(
    reference: Reference,
    final: pd.DataFrame,
    evaluation: pd.DataFrame,
    budgets: Mapping[str, str],
    settings: Settings,
) -> Table:
    """The reference's cells with ours beside them.

    Args:
        reference: the publication.
        final: :func:`gppo.analysis.summary.final_estimates`.
        evaluation: :func:`gppo.analysis.summary.evaluation_summary`.
        budgets: our training budget per env id, as text (``10000 episodes``).
        settings: the estimates' settings (resamples, the end-of-training episodes).
    """
    nan = float("nan")
    data, display = [], []
    for cell in reference.cells:
        ours, ev = _ours(final, cell), _ours(evaluation, cell)
        runs = int(ours["runs"]) if ours is not None else 0
        tail = triple(ours, "tail_iqm")
        iqm = triple(ours, "iqm")
        ev_mean = float(ev["mean"]) if ev is not None else nan
        ev_std = float(ev["std"]) if ev is not None else nan
        budget = budgets.get(cell.env, "")
        data.append(
            {
                "env": cell.env,
                "algorithm": cell.algorithm,
                "paper_budget": f"{cell.episodes} episodes",
                "our_budget": budget,
                "paper_seeds": cell.seeds,
                "our_runs": runs,
                "paper_iqm": cell.iqm,
                "paper_iqm_low": cell.low,
                "paper_iqm_high": cell.high,
                "our_tail_iqm": tail[0],
                "our_tail_iqm_low": tail[1],
                "our_tail_iqm_high": tail[2],
                "our_eval_iqm": iqm[0],
                "our_eval_iqm_low": iqm[1],
                "our_eval_iqm_high": iqm[2],
                "paper_eval_mean": cell.eval_mean,
                "paper_eval_std": cell.eval_std,
                "our_eval_mean": ev_mean,
                "our_eval_std": ev_std,
            }
        )
        no_run = "no run" if not runs else None
        display.append(
            {
                "env": cell.env,
                "algorithm": cell.algorithm,
                "budget: paper / ours": f"{cell.episodes} episodes / {budget or EMPTY}",
                "seeds: paper / ours": f"{cell.seeds} / {runs}",
                "final IQM, paper": interval(cell.iqm, cell.low, cell.high, 2, 1),
                f"IQM of the last {settings.tail_fraction:.0%} of training, ours": no_run
                or interval(*tail, 2, 1),
                "IQM of final evaluation, ours": no_run or interval(*iqm, 2, 1),
                f"evaluation ({cell.eval_episodes} ep.), paper": plus_minus(
                    cell.eval_mean, cell.eval_std
                ),
                "evaluation, ours": no_run or plus_minus(ev_mean, ev_std),
            }
        )
    return Table(
        "paper",
        f"Beside the published values: {reference.citation}",
        pd.DataFrame(data),
        pd.DataFrame(display),
        (
            f"The paper's CIs come from {reference.bootstrap_reps} bootstrap resamples, ours from "
            f"{settings.reps:,}.",
        ),
    )


def order(a: tuple[float, float, float], b: tuple[float, float, float]) -> str:
    """How estimate ``a`` stands to ``b``, each ``(point, low, high)``: ``ahead`` or
    ``behind`` when their intervals are apart, ``overlap`` when they share a value, ``none``
    when either is missing (NaN)."""
    if any(np.isnan(x) for x in (*a, *b)):
        return "none"
    if a[1] > b[2]:
        return "ahead"
    if a[2] < b[1]:
        return "behind"
    return "overlap"


def verdict(published: str, ours: str) -> str:
    """Whether the published :func:`order` of two estimates ``holds`` in ours (both apart the
    same way), ``is reversed`` (both apart, the other way) or ``is not resolved`` (either an
    overlap or missing)."""
    apart = ("ahead", "behind")
    if published not in apart or ours not in apart:
        return "is not resolved"
    return "holds" if published == ours else "is reversed"


def _phrase(name: str, other: str, relation: str) -> str:
    if relation == "overlap":
        return f"the {name} and {other} intervals overlap"
    return f"{name} ahead of {other}" if relation == "ahead" else f"{name} behind {other}"


def findings(data: pd.DataFrame, first: str = "gppo", second: str = "ppo") -> list[str]:
    """What the comparison says, one sentence per environment that the reference reports for
    both algorithms: the reference's order of ``first`` and ``second`` by final IQM, and ours
    by the final evaluation's IQM and by the end-of-training IQM, each with whether the
    intervals are apart and whether the published order holds, is reversed or is not resolved.

    Args:
        data: :func:`comparison_table`'s data, one row per published (env, algorithm).
        first, second: the algorithms compared (GPPO against its PPO baseline).
    """

    def shown(t: tuple[float, float, float]) -> str:
        return interval(*t, 0, 0)

    out = []
    name_a, name_b = first.upper(), second.upper()
    for env in dict.fromkeys(data["env"]):
        rows = data[data["env"] == env].set_index("algorithm")
        if first not in rows.index or second not in rows.index:
            continue
        a, b = rows.loc[first], rows.loc[second]
        theirs = order(triple(a, "paper_iqm"), triple(b, "paper_iqm"))
        parts = [
            f"{env}: the paper has {_phrase(name_a, name_b, theirs)} (final IQM "
            f"{shown(triple(a, 'paper_iqm'))} vs {shown(triple(b, 'paper_iqm'))})"
        ]
        for label, prefix in (
            ("final evaluation", "our_eval_iqm"),
            ("end of training", "our_tail_iqm"),
        ):
            ours = order(triple(a, prefix), triple(b, prefix))
            if ours == "none":
                parts.append(f"ours, {label}: no runs of both")
                continue
            parts.append(
                f"ours, {label}: {_phrase(name_a, name_b, ours)} ({shown(triple(a, prefix))} "
                f"vs {shown(triple(b, prefix))}), the paper's order {verdict(theirs, ours)}"
            )
        out.append("; ".join(parts) + ".")
    return out


def comparison_section(
    reference: Reference, table: Table | None, episodes: int, settings: Settings
) -> Section:
    """The published values beside ours (``table``: :func:`comparison_table`, or None without
    one), what differs, and what the numbers say (:func:`findings`); ``episodes``: the episodes
    of each run's final evaluation."""
    said = tuple(findings(table.data)) if table is not None else ()
    return Section(
        "Beside the paper",
        (
            f"The published values of {reference.citation} beside ours for the same cells "
            "(our runs of that algorithm and environment trained under nominal dynamics).",
            "The protocols differ, so read the columns as context, not as a replication. The "
            "paper's final IQM is over training returns at the end of training, 3 seeds, with a "
            f"CI from {reference.bootstrap_reps} bootstrap resamples. Beside it are two of ours: "
            "the IQM over seeds of each run's mean return of the training episodes in the last "
            f"{settings.tail_fraction:.0%} of its budget (the nearest to theirs), and the IQM of "
            "the final evaluation "
            f"({episodes} episodes), both with {settings.reps:,}-resample CIs. Their evaluation "
            "reports the mean ± std of 100 episodes (our sources do not say of which seeds or "
            "checkpoint); ours pools all final-evaluation episodes of all seeds. Budgets and "
            "seed counts are in the table. Our GPPO also differs from the authors' code on "
            "purpose: a mixture component drawn per env and per step (theirs: one per step, "
            "shared by all envs), actions sampled with the likelihood noise that their "
            "log-probabilities include, each layer's KL counted once, and time-limit truncation "
            "bootstrapped rather than treated as termination.",
            *(
                (
                    "What the numbers say, environment by environment (an estimate is ahead of "
                    "another only where their intervals do not overlap):",
                )
                if said
                else ()
            ),
        ),
        (table,) if table is not None else (),
        items=said,
    )
