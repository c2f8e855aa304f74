"""The report's words: its sections in reading order, each saying what was computed, from what.

The sections on the study's own results are written here, from a :class:`Material`; those on
the seeds needed, the paper, the protocols and the provenance by the modules that own those
tables (:mod:`~gppo.analysis.seeds_needed`, :mod:`~gppo.analysis.paper`,
:mod:`~gppo.analysis.protocols`, :mod:`~gppo.analysis.provenance`). Every number in the text
comes from the frames, the options or the estimates, so the text is as reproducible as the
tables (no dates, no timings).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from gppo.analysis.behaviour import STILL_DISTANCE, barely_moving, measures_distance, still_runs
from gppo.analysis.document import Section
from gppo.analysis.figures import FigureFile
from gppo.analysis.frames import StudyFrames
from gppo.analysis.grid import grid_tasks
from gppo.analysis.paper import Reference, comparison_section
from gppo.analysis.protocols import protocols_section
from gppo.analysis.provenance import provenance_section
from gppo.analysis.scores import KNOWN_RETURN_RANGE, label, reference_perturbation, tasks
from gppo.analysis.seeds_needed import seeds_section
from gppo.analysis.settings import Settings
from gppo.analysis.summary import Estimates
from gppo.analysis.tables import Table
from gppo.analysis.wording import headline_mode, intervals, plural


@dataclass(frozen=True)
class Material:
    """What the sections are written from: the frames, their estimates, the tables made and the
    figures drawn of them (by name), and the estimates' settings."""

    frames: StudyFrames
    est: Estimates
    made: Mapping[str, Table]
    drawn: Mapping[str, FigureFile]
    settings: Settings

    def tables(self, *names: str) -> tuple[Table, ...]:
        """The tables of ``names`` that were made, in that order."""
        return tuple(self.made[n] for n in names if n in self.made)

    def figures(self, *names: str) -> tuple[FigureFile, ...]:
        """The figures of ``names`` that were drawn, in that order."""
        return tuple(self.drawn[n] for n in names if n in self.drawn)


def _episodes(frames: StudyFrames) -> int:
    """The episodes of each run's final evaluation."""
    return int(frames.cells["eval_episodes"].iloc[0])


def overview(m: Material) -> Section:
    """What the study is, which runs are used, and how every number is computed."""
    frames = m.frames
    cells = frames.cells
    seeds = cells["seed"].nunique()
    used = len(frames.finished)
    mode = headline_mode(frames)
    episodes = _episodes(frames)
    ref = reference_perturbation(frames)
    return Section(
        "Overview",
        (
            f"Study `{frames.study}` (config hash `{frames.provenance.get('study_hash', '?')}`): "
            f"{plural(len(cells), 'planned run')}, {plural(len(frames.algorithms), 'algorithm')} "
            f"x {plural(len(tasks(frames)), 'task')} x {plural(seeds, 'seed')}; "
            + (
                "all finished and are used."
                if used == len(cells)
                else f"{used} finished and are used, {len(cells) - used} not (listed below)."
            )
            + " A task is an environment trained under one perturbation; a run is one seed of "
            "one algorithm on one task.",
            f"A run's final score is its final evaluation's mean return over {episodes} "
            f"episodes on `{ref}` dynamics ({mode}), as logged in MLflow "
            f"(`final/{ref.replace('=', ':')}/return_mean`). The IQM is the mean of the middle "
            "50% of the scores (int(n/4) cut from each end; with 3 runs it is their mean). "
            f"Intervals are {intervals(m.settings)}: the same data give the same digits.",
        ),
    )


def runs_not_used(m: Material) -> Section:
    """The planned runs without a finished run, and anything that could not be read."""
    frames = m.frames
    missing = frames.unfinished
    items = tuple(f"{r.status}: `{r.name}`" for r in missing.itertuples())
    items += tuple(frames.problems)
    text = (
        "Every planned run finished and was read."
        if not items
        else f"{len(missing)} planned runs have no finished run with the current config hash "
        "and are left out; the table cells they leave short are marked with * (fewer runs) or "
        "say 'no finished run'. Everything else is computed from the runs that finished. "
        "The full list of planned runs with their MLflow run ids is `tables/runs.csv`."
    )
    return Section("Runs not used", (text,), items=items)


def final_performance(m: Material) -> Section:
    """The final table, the aggregates and the profiles."""
    settings = m.settings
    known = sorted({t.env for t in tasks(m.frames) if t.env in KNOWN_RETURN_RANGE})
    gap = (
        f"The optimality gap (how far scores fall short of the best possible return, scores "
        f"above it counting as it) applies only where that return is known ({', '.join(known)})."
        if known
        else "No task here has a known best return, so the optimality gap is not shown."
    )
    norm = (
        "For the aggregates and the profiles each task's scores are normalised to [0, 1]: by "
        "the known return range where there is one"
        + (f" ({', '.join(known)}: 0 to {KNOWN_RETURN_RANGE[known[0]][1]:g})" if known else "")
        + ", else by the lowest and highest final score of any run of the task in this study "
        "(0: the study's worst run, 1: its best), so they compare algorithms within this study "
        f"only. Aggregates are over the {plural(len(m.est.matrix.tasks), 'task')} that every "
        "algorithm has runs of (with one task they are its scores on the normalised scale); "
        "rliable's median and mean are over per-task means, its IQM over all runs x tasks."
    )
    return Section(
        "Final performance",
        (
            "Per algorithm and task: IQM, mean and median of the runs' final scores over seeds "
            f"(the median is over runs), with {settings.confidence:.0%} CIs. {gap} The "
            "end-of-training IQM is over each run's mean return of the training episodes that "
            f"ended in the last {settings.tail_fraction:.0%} of its budget (its last episode "
            "if none did).",
            norm,
        ),
        m.tables("final", "aggregate"),
        m.figures("aggregate", "profiles"),
    )


def evaluation(m: Material) -> Section:
    """Mean ± std over the evaluation episodes."""
    episodes = _episodes(m.frames)
    ref = reference_perturbation(m.frames)
    return Section(
        f"Evaluation over {episodes} episodes",
        (
            f"Mean ± std of the returns of every final evaluation episode on `{ref}`, the "
            f"episodes of all seeds pooled ({episodes} per run, read from each run's "
            "`evaluation.csv`), as the paper reports its evaluation; std is the population std "
            "(ddof 0).",
        ),
        m.tables("evaluation"),
    )


def robustness(m: Material) -> Section:
    """The robustness table and curves."""
    frames = m.frames
    ref = reference_perturbation(frames)
    others = [
        p
        for p in frames.eval_perturbations
        if not frames.final[frames.final["eval_perturbation"] == p]["gravity_scale"].notna().any()
    ]
    figure = (
        "The figure plots the IQM against the gravity scale for the perturbations that only "
        "change vertical gravity (Moon: 1.62/9.81 = 0.165 on MuJoCo tasks)"
        + (f"; {', '.join(others)} appear in the table only." if others else ".")
        if "robustness" in m.drawn
        else "With fewer than two gravity settings evaluated there is no robustness curve."
    )
    paragraphs = [
        "Every trained model is evaluated on each evaluation perturbation "
        f"({', '.join(frames.eval_perturbations)}). Per perturbation: the IQM of the runs' "
        "final mean returns with its CI, their mean ± std over seeds, and the change of the "
        f"IQM from `{ref}` (point estimates, absolute and relative). {figure}"
    ]
    still = standing_still(frames)
    if still:
        paragraphs.append(still)
    return Section(
        "Robustness",
        tuple(paragraphs),
        m.tables("robustness"),
        m.figures("robustness"),
    )


def standing_still(frames: StudyFrames) -> str:
    """The sentence naming the policies that barely move (:func:`~gppo.analysis.behaviour.
    barely_moving`), or saying that none does; empty when no task reports a distance."""
    if not measures_distance(frames):
        return ""
    still = barely_moving(frames)
    limit = f"{STILL_DISTANCE:g} m"
    runs = _still_runs_sentence(frames, limit)
    if still.empty:
        if runs:
            return (
                "Every cell's policies move on average (no mean forward distance is under "
                f"{limit}), but not every run's. {runs}"
            )
        return (
            f"Every policy moves: no mean forward distance is under {limit}, so no return "
            "here is earned by standing still."
        )
    cells = []
    for (algorithm, task), group in still.groupby(["algorithm", "label"], sort=False):
        where = "; ".join(f"{r.eval_perturbation}: {r.distance:.2f} m" for r in group.itertuples())
        cells.append(f"{algorithm} on {task} ({where})")
    return (
        f"These policies barely move (mean forward distance under {limit}): "
        + ", ".join(cells)
        + ". Their returns are not earned by moving forward: on a task that pays for every step "
        "alive (Walker2d-v5: +1 a step) a policy that stands for its 1000 steps scores about "
        "1000 under any gravity, so read their robustness with the episode lengths beside it."
        + (f" {runs}" if runs else "")
    )


def _still_runs_sentence(frames: StudyFrames, limit: str) -> str:
    """The runs that barely move on the reference dynamics, one by one (a cell's mean can
    hide them); empty when none does."""
    reference = reference_perturbation(frames)
    runs = still_runs(frames, reference)
    if runs.empty:
        return ""
    cells = []
    for (algorithm, task), group in runs.groupby(["algorithm", "label"], sort=False):
        each = ", ".join(
            f"seed {r.seed} (return {r.return_mean:.0f}, {r.length_mean:.0f} steps an episode, "
            f"{r.distance_mean:.2f} m)"
            for r in group.itertuples()
        )
        cells.append(f"{algorithm} on {task}, {len(group)} of {group['of'].iloc[0]} runs: {each}")
    return (
        f"Run by run on `{reference}`, these barely move (under {limit}): " + "; ".join(cells) + "."
    )


def walking_in_training(m: Material) -> Section:
    """When in training the policies walked, or stopped walking: the training distance table."""
    return Section(
        "Walking in training",
        (
            "A return does not say whether a policy walks: on Walker2d-v5 and Hopper-v5 a "
            "policy that stands earns 1 a step. This table gives, over the training budget, "
            "the forward distance of the training episodes (read off their returns and "
            "lengths) and their length, so a run that learned to stand shows where it did.",
        ),
        m.tables("training_distance"),
    )


def robustness_grid(m: Material) -> Section:
    """The robustness grid: the worst case over the grid, its table and heatmaps."""
    frames = m.frames
    axes = frames.grid_axes
    scales = "; ".join(
        f"{axis} " + ", ".join(f"x{v:g}" for v in sorted(set(frames.grid[axis].astype(float))))
        for axis in axes
    )
    points = frames.grid["grid_point"].nunique()
    labels = [label(frames, t) for t in grid_tasks(frames)]
    episodes = (
        f", {plural(frames.grid_episodes, 'episode')} per point" if frames.grid_episodes > 0 else ""
    )
    mode = headline_mode(frames)
    heatmaps = (
        "The figures show, per task, the mean return over runs"
        + (" and over the third axis" if len(axes) == 3 else "")
        + " at each pair of scales, one row per algorithm, on one colour scale per figure."
        if len(axes) > 1
        else f"The figures show, per task, the mean return over runs at each {axes[0]} scale."
    )
    return Section(
        "Robustness grid",
        (
            f"Every trained model of {', '.join(labels)} is also evaluated on each point of a "
            f"grid of dynamics scales ({scales}: {plural(points, 'point')}{episodes}, "
            f"{mode}). As in RRLS (the Robust Reinforcement Learning Suite), a run's worst case "
            "is the minimum over the grid's points of its mean return at that point; the table "
            "then aggregates the runs' worst cases over seeds, their IQM and mean with "
            f"{intervals(m.settings)}. Beside them: the IQM over seeds of each run's mean "
            "return over the grid, the point where most runs have their worst case, and the "
            "mean episode length"
            + (" and forward distance" if m.est.grid["worst_distance"].notna().any() else "")
            + f" at each run's worst point. {heatmaps}",
        ),
        m.tables("grid"),
        m.figures(*(n for n in m.drawn if n.startswith("grid_"))),
    )


def improvement(m: Material) -> Section:
    """Probability of improvement."""
    return Section(
        "Probability of improvement",
        (
            "P(X > Y): the probability that a run of X scores above a run of Y on the same task "
            "(ties count half: the Mann-Whitney U statistic over n_X n_Y), per task and "
            "averaged over the tasks both have runs of, with CIs from resampling each "
            "algorithm's runs independently within each task. 0.5 means no difference; P(Y > X) "
            "is 1 - P(X > Y).",
        ),
        m.tables("improvement"),
        m.figures("improvement"),
    )


def curves(m: Material) -> Section:
    """Learning curves, and GPPO's uncertainty where its figure is drawn."""
    settings = m.settings
    reps = min(settings.curve_reps, settings.reps)
    paragraphs = [
        "IQM over seeds of the training episode returns, against episodes where the task's "
        "budget counts episodes and against env steps otherwise. Each run's returns are "
        f"averaged within {settings.curve_points} equal bins up to the shortest run's end; the "
        f"bands are {settings.confidence:.0%} CIs from {reps:,} resamples per point "
        "(`tables/curves.csv` holds every point)."
    ]
    if "gppo_uncertainty" in m.drawn:
        paragraphs.append(
            "GPPO's uncertainty over training, on each rollout before the update that uses it: "
            "the mean predictive std of the action mixture and of the value mixture (return "
            "units), and the value calibration, the share of value targets inside the central "
            "50% and 90% predictive intervals (calibrated: 0.5 and 0.9). IQM over seeds, with "
            "bands as above."
        )
    return Section(
        "Learning curves",
        tuple(paragraphs),
        (),
        m.figures("learning_curves", "gppo_uncertainty"),
    )


def sections(
    frames: StudyFrames,
    est: Estimates,
    made: Mapping[str, Table],
    drawn: Mapping[str, FigureFile],
    settings: Settings,
    reference: Reference | None,
) -> Sequence[Section]:
    """The report's sections in reading order."""
    m = Material(frames, est, made, drawn, settings)
    out = [
        overview(m),
        runs_not_used(m),
        final_performance(m),
        evaluation(m),
        robustness(m),
        *((walking_in_training(m),) if "training_distance" in made else ()),
        *((robustness_grid(m),) if not frames.grid.empty else ()),
        improvement(m),
        curves(m),
    ]
    if "seeds" in made:
        out.append(seeds_section(made["seeds"]))
    if reference is not None:
        out.append(comparison_section(reference, made.get("paper"), _episodes(frames), settings))
    if "protocols" in made:
        out.append(protocols_section(made["protocols"], frames))
    out.append(provenance_section(frames))
    return out
