"""A study's report: estimates, tables, figures and text, written atomically to one folder.

:func:`write_report` takes the tidy frames (:mod:`gppo.analysis.frames`) and writes::

    <out>/report.md, report.html      the text, tables and figures (HTML: self-contained)
    <out>/tables/<name>.md|.tex|.csv  final, aggregate, evaluation, robustness, grid (when the
                                      study has a robustness grid), improvement, paper (when
                                      compared), runs
    <out>/figures/<name>.png|.pdf     learning_curves, aggregate, profiles, improvement,
                                      robustness, gppo_uncertainty (those with data), and a
                                      grid_<task> per task of the robustness grid
    <out>/provenance.json             config hash, commits, versions, MLflow run ids

Everything is computed into a temporary folder beside ``out`` and renamed into place, so a
failed or interrupted report leaves the previous one as it was. Every file is a function of
the frames and the options: running the report again gives the same bytes.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gppo.analysis import figures, paper, protocols, seeds_needed, summary, table_formats, tables
from gppo.analysis.behaviour import still_runs
from gppo.analysis.document import html_document, markdown
from gppo.analysis.frames import StudyFrames
from gppo.analysis.grid import grid_tasks
from gppo.analysis.scores import Task, label, reference_perturbation
from gppo.analysis.settings import Settings
from gppo.analysis.text import sections
from gppo.errors import UsageError
from gppo.folders import check_writable

log = logging.getLogger(__name__)

#: ``on_stage(message)``: hears a line per stage of the work (the CLI prints it).
StageSink = Callable[[str], None]
#: Bootstrap resamples of a final report, and of ``--quick``.
DEFAULT_REPS, QUICK_REPS = 50_000, 2_000
#: Fewer resamples than this make the ends of a 95% CI noise.
MIN_REPS = 100
#: The file that marks a folder as a report (a folder without it is never replaced).
_MARKER = "report.md"
#: Sub-reports other commands write into a study's report folder, kept when the report is
#: rewritten (``gppo-study tune`` writes ``<output>/report/tuning``).
KEPT = ("tuning",)


class EmptyStudyError(Exception):
    """The study has no finished run, so there is nothing to report."""


@dataclass(frozen=True)
class ReportOptions:
    """How a report is computed.

    Attributes:
        settings: resamples, seed, CI size and curve settings of the estimates.
        compare: ``auto`` (the paper's table when the study has one of its cells), ``none``,
            or a name in :data:`gppo.analysis.paper.REFERENCES`.
    """

    settings: Settings = field(default_factory=Settings)
    compare: str = "auto"

    def __post_init__(self) -> None:
        if self.settings.reps < MIN_REPS:
            raise UsageError(
                f"--reps {self.settings.reps}: use at least {MIN_REPS} bootstrap resamples "
                f"(default {DEFAULT_REPS:,}, --quick {QUICK_REPS:,})"
            )
        known = ("auto", "none", *paper.REFERENCES)
        if self.compare not in known:
            raise UsageError(
                f"--compare {self.compare}: unknown target (known: {', '.join(known)})"
            )

    def reference(self, frames: StudyFrames) -> paper.Reference | None:
        """The publication to set beside the study, if any."""
        if self.compare == "none":
            return None
        if self.compare == "auto":
            ref = paper.PAPER
            return ref if paper.overlaps(ref, frames.algorithms, frames.envs) else None
        return paper.REFERENCES[self.compare]


def check_output(out: Path) -> None:
    """Refuse to replace a folder that holds anything but an earlier report, and a folder that
    cannot be made or written (:func:`~gppo.folders.check_writable`; nothing is created).

    Raises:
        UsageError: ``out`` is a file, a folder without ``report.md`` that holds anything but
            the sub-reports in :data:`KEPT`, or a folder that cannot be made or written.
    """
    if out.is_file():
        raise UsageError(f"--out {out}: is a file, not a folder")
    # The report is staged beside the folder and renamed into place: an existing folder's
    # parent is written too.
    check_writable(out.parent if out.is_dir() else out, "--out")
    foreign = [p for p in out.iterdir() if p.name not in KEPT] if out.is_dir() else []
    if foreign and not (out / _MARKER).is_file():
        raise UsageError(
            f"--out {out}: the folder holds other files and no earlier report; "
            "choose a new or empty folder"
        )


def _no_runs_message(frames: StudyFrames) -> str:
    counts = frames.cells["status"].value_counts()
    states = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    uri = frames.provenance.get("tracking_uri", "its store")
    return (
        f"study {frames.study!r} has no finished runs in {uri} ({states}): nothing to report; "
        "run the study first (gppo-study run <study.yaml>)"
    )


def write_report(
    frames: StudyFrames, out: Path, options: ReportOptions, on_stage: StageSink | None = None
) -> Path:
    """Compute the report of ``frames`` and write it to ``out`` (replacing an earlier one).

    Raises:
        EmptyStudyError: no planned cell has a finished run.
        UsageError: ``out`` cannot take a report (:func:`check_output`).
    """
    say = on_stage or (lambda message: None)
    if frames.finished.empty or frames.final.empty:
        raise EmptyStudyError(_no_runs_message(frames))
    check_output(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / f".{out.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    staging.mkdir()
    try:
        _write(frames, staging, options, say)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    for name in KEPT:
        if (out / name).exists():
            (out / name).rename(staging / name)
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}"
        out.rename(old)
    staging.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    say(f"wrote {out}/report.md and report.html")
    return out


def _published(
    reference: paper.Reference | None, frames: StudyFrames
) -> dict[str, dict[str, float]]:
    """Per task label (the environments trained under nominal dynamics), the reference's
    final IQM of each algorithm it reports there."""
    out: dict[str, dict[str, float]] = {}
    for cell in reference.cells if reference is not None else ():
        if cell.env in frames.envs and "nominal" in frames.train_perturbations:
            task = label(frames, Task(cell.env, "nominal"))
            out.setdefault(task, {})[cell.algorithm] = cell.iqm
    return out


def _figures(
    est: summary.Estimates,
    frames: StudyFrames,
    folder: Path,
    say: StageSink,
    reference: paper.Reference | None = None,
) -> dict[str, figures.FigureFile]:
    colours = figures.palette(frames.algorithms)
    published = _published(reference, frames)
    drawn = {
        "learning_curves": (
            figures.learning_curves(est.curves, colours, published),
            "Learning curves",
        ),
        "aggregate": (figures.interval_estimates(est.aggregate, colours), "Aggregate estimates"),
        "profiles": (figures.performance_profiles(est.profiles, colours), "Performance profiles"),
        "improvement": (figures.improvement(est.improvement), "Probability of improvement"),
        "robustness": (figures.robustness(est.robustness, colours), "Robustness to gravity"),
        "gppo_uncertainty": (figures.gppo_uncertainty(est.curves), "GPPO's uncertainty"),
    }
    folder.mkdir()
    out = {}
    for name, (fig, title) in drawn.items():
        if fig is None:
            continue
        say(f"figure {name}")
        figures.save(fig, folder, name)
        out[name] = figures.FigureFile(name, title, _CAPTIONS[name])
    for task in grid_tasks(frames):
        shown = label(frames, task)
        fig = figures.grid_heatmaps(
            frames.grid, task, shown, frames.algorithms, frames.grid_axes, colours
        )
        if fig is None:
            continue
        name = figures.grid_figure_name(shown)
        say(f"figure {name}")
        figures.save(fig, folder, name)
        out[name] = figures.FigureFile(
            name, f"Robustness grid: {shown}", _grid_caption(frames.grid_axes)
        )
    return out


def _grid_caption(axes: tuple[str, ...]) -> str:
    if len(axes) == 1:
        return f"Mean return over runs at each {axes[0]} scale of the grid (1 = nominal)."
    third = " and over the third axis" if len(axes) == 3 else ""
    return (
        "Mean return over runs" + third + " at each pair of scales, per algorithm (rows) and "
        "pair of axes (columns), on one colour scale; the worst case of a run is the lowest "
        "point of its own grid, in the table."
    )


_CAPTIONS = {
    "learning_curves": "IQM over seeds of the training returns, with 95% CI bands.",
    "aggregate": "Aggregate metrics of the normalised final scores, with 95% CIs (black: point).",
    "profiles": "Fraction of runs whose normalised final score exceeds each threshold.",
    "improvement": "P(a run of X beats a run of Y), averaged over tasks; 0.5: no difference.",
    "robustness": "IQM final return against the gravity scale (1 = nominal), with 95% CIs.",
    "gppo_uncertainty": "GPPO's predictive std and value calibration over training "
    "(dotted: the calibrated 0.5 and 0.9).",
}


def _write(frames: StudyFrames, folder: Path, options: ReportOptions, say: StageSink) -> None:
    settings = options.settings
    est = summary.estimate_all(frames, settings, say)
    reference = options.reference(frames)
    ref_pert = reference_perturbation(frames)
    made = {
        "final": tables.final_table(est.final),
        "aggregate": tables.aggregate_table(est.aggregate, est.matrix),
        "evaluation": tables.evaluation_table(est.evaluation, ref_pert),
        "robustness": tables.robustness_table(est.robustness, ref_pert),
        **(
            {"grid": tables.grid_table(est.grid, frames.grid_episodes)}
            if not est.grid.empty
            else {}
        ),
        **(
            {
                "training_distance": tables.training_distance_table(
                    est.training_distance,
                    still_runs(frames, ref_pert),
                    frames.final[frames.final["eval_perturbation"] == ref_pert],
                    ref_pert,
                )
            }
            if not est.training_distance.empty
            else {}
        ),
        "improvement": tables.improvement_table(est.improvement),
        "runs": tables.runs_table(frames.cells),
    }
    if reference is not None:
        made["paper"] = paper.comparison_table(
            reference, est.final, est.evaluation, _budgets(frames), settings
        )
        if protocols.protocol_pairs(protocols.frames_entries(frames)):
            say("GPPO against PPO protocol by protocol")
            made["protocols"] = protocols.protocol_table(frames, reference, settings)
    say("how many seeds each comparison needs")
    seeds = seeds_needed.seeds_data(frames, ref_pert, settings)
    if not seeds.empty:
        made["seeds"] = seeds_needed.seeds_table(seeds, ref_pert)
    say("tables")
    (folder / "tables").mkdir()
    for table in made.values():
        for ext, render in (
            ("md", table_formats.to_markdown),
            ("tex", table_formats.to_latex),
            ("csv", table_formats.to_csv),
        ):
            (folder / "tables" / f"{table.name}.{ext}").write_text(render(table), encoding="utf-8")
    curves = tables.Table("curves", "Learning and uncertainty curves", est.curves, est.curves)
    (folder / "tables" / "curves.csv").write_text(table_formats.to_csv(curves), encoding="utf-8")
    drawn = _figures(est, frames, folder / "figures", say, reference)
    parts = sections(frames, est, made, drawn, settings, reference)
    title = f"Report: study {frames.study}"
    (folder / "report.md").write_text(markdown(title, parts), encoding="utf-8")
    (folder / "report.html").write_text(
        html_document(title, parts, folder / "figures"), encoding="utf-8"
    )
    (folder / "provenance.json").write_text(
        json.dumps(dict(frames.provenance), indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )


def _budgets(frames: StudyFrames) -> dict[str, str]:
    first = frames.cells.groupby("env")[["budget_amount", "budget_unit"]].first()
    return {str(env): f"{int(r.budget_amount)} {r.budget_unit}" for env, r in first.iterrows()}
