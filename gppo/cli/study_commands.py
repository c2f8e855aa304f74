"""The study commands: ``plan``, ``status``, ``run``, ``tune`` and ``report``.

Each reads the study file first, with YAML alone, so that a file that cannot be read is one line
before the engine, MLflow or the statistics are imported; then each imports what it uses."""

from __future__ import annotations

import argparse
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from gppo import arithmetic
from gppo.cli.console import err, out, status_line, watched
from gppo.cli.progress_lines import LiveDisplay, PlainProgress, trial_line
from gppo.uris import redact


def study_spec(path: str) -> Any:
    """The study's spec. The file is read first, with YAML alone: a file that is missing, not
    a study file's shape or not YAML is one line before the engine is imported."""
    from gppo.spec.study_file import read_study

    data, root = read_study(path)
    from gppo.spec.study_spec import validate_study

    return validate_study(data, root, path)


def study_and_plan(path: str) -> tuple[Any, Any]:
    """The study's spec and plan."""
    spec = study_spec(path)
    from gppo.spec.plan import expand

    return spec, expand(spec)


def cmd_plan(args: argparse.Namespace) -> int:
    spec, plan = study_and_plan(args.study)
    from gppo.spec.plan import plan_table

    if args.estimate:  # the calibration computes as the study's runs will
        arithmetic.enter(spec.arithmetic, args.may_restart)
    out.print(plan_table(plan, None))
    out.print(f"{len(plan.runs)} runs in study {spec.name!r}")
    if args.estimate:
        from gppo.study.estimate import (
            calibration_copies,
            estimate,
            estimate_summary,
            estimate_table,
        )

        workers = args.workers
        if workers is None and spec.executor.kind == "local":
            workers = spec.executor.workers

        def calibrated(run: Any, speed: Any) -> None:
            err.print(
                f"calibrated {run.algorithm} on {run.env_id} ({run.num_envs} envs): "
                f"{speed.train_steps_per_s:,.0f} training env-steps/s, "
                f"{speed.eval_steps_per_s:,.0f} evaluation env-steps/s"
            )

        together = calibration_copies(workers)
        copies = f", {together} copies at once as {together} workers run" if together > 1 else ""
        err.print(f"calibrating: a short training run per algorithm and environment{copies} ...")
        est = estimate(plan, workers, calibrated)
        out.print(estimate_table(est))
        for line in estimate_summary(est):
            out.print(line)
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    spec, plan = study_and_plan(args.study)
    from gppo.spec.plan import plan_table
    from gppo.study.runner import saved_steps, statuses

    states = statuses(spec, plan)
    out.print(plan_table(plan, states, saved_steps(spec, plan)))
    counts: dict[str, int] = {}
    for state in states.values():
        counts[state] = counts.get(state, 0) + 1
    out.print(", ".join(f"{n} {state}" for state, n in sorted(counts.items())))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    spec, plan = study_and_plan(args.study)
    from rich.live import Live

    from gppo.study.executors import make_executor
    from gppo.study.progress import every
    from gppo.study.runner import check_study, run_study, statuses

    arithmetic.enter(spec.arithmetic, args.may_restart)
    executor = make_executor(spec, args.workers)
    check_study(spec)
    todo = [
        r.name
        for r, s in zip(plan.runs, statuses(spec, plan).values(), strict=True)
        if s != "FINISHED"
    ]
    out.print(
        f"study {spec.name!r}: {len(plan.runs)} runs, {len(todo)} to run; "
        f"tracking {redact(spec.tracking_uri)}"
    )
    if watched():
        display = LiveDisplay(todo)
        with Live(display.render(), console=out, refresh_per_second=2, transient=False) as live:

            def events(event: Any) -> None:
                display(event)
                live.update(display.render())

            result = run_study(spec, plan, executor, events)
        out.print()
    else:
        plain = PlainProgress(todo)
        with every(args.status_interval, plain.status):
            result = run_study(spec, plan, executor, plain)
    finished = sum(o.status == "FINISHED" for o in result.outcomes)
    out.print(
        f"done: {finished} finished, {len(result.failed)} failed, "
        f"{len(result.skipped)} already finished (skipped)"
    )
    for outcome in result.failed:
        out.print(f"  {outcome.status}: {outcome.name}: {outcome.error}")
    from gppo.tracking.answer import answer_study  # the statistics: seconds to import

    answered = answer_study(spec, plan)
    if answered is not None:
        out.print(answered)
    return 1 if result.failed else 0


def cmd_tune(args: argparse.Namespace) -> int:
    spec = study_spec(args.study)  # the study file's errors first, before Optuna is imported
    from gppo.study.progress import TuningProgress, every
    from gppo.tuning.export import export_best
    from gppo.tuning.figures import write_tuning_figures
    from gppo.tuning.job import tuning_job
    from gppo.tuning.runner import check_tuning, figures_folder, run_tuning
    from gppo.tuning.search import decoded_params, open_study, quiet_optuna

    quiet_optuna()  # one line per trial is ours
    arithmetic.enter(spec.arithmetic, args.may_restart)
    job = tuning_job(spec, args.storage, args.workers)
    check_tuning(job, Path(args.export) if args.export else None, args.force)
    t = job.tuning
    out.print(
        f"tuning {t.algorithm} on {t.env}: {t.trials} trials x {len(t.seeds)} seeds x "
        f"{t.budget}, {t.sampler.kind} sampler, {t.pruner.kind} pruner, "
        f"{args.workers} worker(s)"
    )
    out.print(f"optuna study {job.optuna_name!r} in {redact(job.storage)}")
    progress = TuningProgress(t.trials)

    def events(event: Any) -> None:
        progress.update(event)
        out.print(trial_line(event))

    def status() -> None:
        out.print(status_line(progress.standing(), "trials"))

    # On a terminal the trial lines are the progress; elsewhere status lines come too.
    with nullcontext() if watched() else every(args.status_interval, status):
        result = run_tuning(job, args.workers, events, progress.resumed)
    if result.recovered:
        out.print(f"{result.recovered} trial(s) left RUNNING by a dead process were failed")
    counts: dict[str, int] = {}
    for trial in result.trials:
        counts[trial.state.name] = counts.get(trial.state.name, 0) + 1
    out.print(
        f"done: ran {result.ran} trial(s) now; the study has "
        + ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))
    )
    best = result.best
    if best is not None:
        params = decoded_params(t, best.params)
        out.print(f"best: trial {best.number}, objective {best.value:.4g}, {params}")
    folder = figures_folder(job)
    written = write_tuning_figures(open_study(job), folder)
    out.print(
        f"figures in {folder}: "
        + ", ".join(name for name, where in written.items() if not where.startswith("left out"))
    )
    if args.export:
        export_best(result, job, Path(args.export))
        out.print(f"wrote {args.export}")
    out.print(f"browse it: optuna-dashboard {redact(job.storage)}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    spec, plan = study_and_plan(args.study)
    from gppo.analysis.report import (
        DEFAULT_REPS,
        QUICK_REPS,
        EmptyStudyError,
        ReportOptions,
        check_output,
        write_report,
    )
    from gppo.analysis.settings import Settings
    from gppo.tracking.answer import publish_answer
    from gppo.tracking.results import load_results, resolve_store

    reps = args.reps or (QUICK_REPS if args.quick else DEFAULT_REPS)
    options = ReportOptions(Settings(reps=reps, seed=args.seed), args.compare)
    folder = Path(args.out) if args.out else Path(spec.output) / "report"
    check_output(folder)
    uri = resolve_store(spec, args.store)
    started = time.perf_counter()

    def stage(message: str) -> None:
        out.print(f"[{time.perf_counter() - started:5.1f}s] {message}")

    frames = load_results(spec, plan, uri, stage)
    try:
        write_report(frames, folder, options, stage)
    except EmptyStudyError as error:
        err.print(f"gppo-study: {error}")
        return 1
    # A store given with --store is read, not written (a copy's artifacts live elsewhere).
    answered = (
        None if args.store else publish_answer(uri, frames, options.settings, "report", folder)
    )
    unused = len(frames.unfinished)
    out.print(
        f"report of study {spec.name!r}: {len(frames.finished)} runs used, {unused} not"
        f"{' (listed in the report)' if unused else ''}, {reps:,} bootstrap resamples; "
        f"open {folder}/report.html"
    )
    if answered is not None:
        out.print(answered)
    return 0
