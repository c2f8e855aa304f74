"""``gppo-study``: the command line. It parses, calls the library, and prints; nothing else."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Sequence
from contextlib import nullcontext
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from rich.console import Console

# Only what parsing and one-line errors need is imported here: torch, MLflow and the
# statistics take seconds to import, and --help, --version and a bad argument or study file
# answer without them. Each command imports what it uses.
from gppo import arithmetic
from gppo.algorithms.catalogue import CONFIGS
from gppo.errors import NumericalError, Terminated, UsageError, raise_terminated
from gppo.seeds import MAX_SEED
from gppo.uris import redact

if TYPE_CHECKING:
    from gppo.algorithms import Budget, Progress

# No markup (labels contain brackets), no wrapping (an error is one line, whatever the width).
out = Console(
    highlight=False, markup=False, soft_wrap=True, width=None if sys.stdout.isatty() else 160
)
err = Console(stderr=True, highlight=False, markup=False, soft_wrap=True)


def _parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are read as a study file reads them (data only, no tags,
    ``1e30`` a number as in YAML 1.2)."""
    from gppo.study.study_file import StudyFileError, parse_yaml

    overrides: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects key=value, got {item!r}")
        try:
            overrides[key.strip()] = parse_yaml(value, f"--set {key.strip()}")[0]
        except StudyFileError as error:  # one value, so no line number: what is wrong with it
            raise UsageError(f"--set {key.strip()}: {error.problem}") from None
    return overrides


class ProgressPrinter:
    """Prints one progress line at most every ``interval`` seconds (and at the end)."""

    def __init__(self, label: str, budget: Budget, interval: float = 5.0) -> None:
        self.label, self.budget, self.interval = label, budget, interval
        self.recent: deque[float] = deque(maxlen=10)
        self.started = self.last = time.perf_counter()

    def __call__(self, progress: Progress) -> None:
        self.recent.extend(progress.episode_returns)
        now = time.perf_counter()
        done = progress.env_steps if self.budget.unit == "steps" else progress.episodes
        if now - self.last < self.interval and done < self.budget.amount:
            return
        self.last = now
        fraction = min(done / self.budget.amount, 1.0)
        eta = (now - self.started) * (1 - fraction) / max(fraction, 1e-9)
        ret = f"{sum(self.recent) / len(self.recent):9.1f}" if self.recent else "        -"
        out.print(
            f"[{self.label}] {done:>9,}/{self.budget.amount:,} {self.budget.unit}  "
            f"episodes {progress.episodes:>6,}  return(last {len(self.recent)}) {ret}  "
            f"{progress.metrics.get('sps', 0.0):7,.0f} steps/s  ETA {eta:5.0f}s"
        )


#: The ``train`` options a resumed run takes from the run it continues (``train_args.json``).
TRAIN_ARGS = (
    "algo", "env", "seed", "steps", "episodes", "perturb", "eval_perturb", "eval_episodes",
    "stochastic", "num_envs", "set", "out", "checkpoint_every", "arithmetic",
)  # fmt: skip


def _train_args(args: argparse.Namespace) -> argparse.Namespace:
    """The options of the run to train: as given, or, with ``--resume DIR``, those saved in
    ``DIR/train_args.json`` by the run being continued (only --device and --threads may be
    given beside it)."""
    if args.resume is None:
        missing = [f"--{n}" for n in ("algo", "env") if getattr(args, n) is None]
        if args.steps is None and args.episodes is None:
            missing.append("--steps or --episodes")
        if missing:
            raise UsageError(f"train needs {', '.join(missing)} (or --resume DIR)")
        return args
    given = [f"--{n.replace('_', '-')}" for n in ("algo", "env", "steps", "episodes", "out")]
    given = [g for g, n in zip(given, ("algo", "env", "steps", "episodes", "out"), strict=True)
             if getattr(args, n) is not None]  # fmt: skip
    if given:
        raise UsageError(f"--resume continues a run with its own options; drop {', '.join(given)}")
    from gppo.run_folder import RunFolder

    saved = RunFolder(Path(args.resume)).read_options(f"--resume {args.resume}")
    resumed = argparse.Namespace(**vars(args))
    for name in TRAIN_ARGS:
        # A run saved before the arithmetic was recorded computed natively.
        setattr(resumed, name, saved.get(name, "native") if name == "arithmetic" else saved[name])
    return resumed


def cmd_train(args: argparse.Namespace) -> int:
    args = _train_args(args)
    arithmetic.enter(args.arithmetic, args.may_restart)
    from gppo.algorithms import Budget, Checkpointing, get_algorithm
    from gppo.algorithms.presets import preset_overrides
    from gppo.envs import EnvSpec, parse_perturbation
    from gppo.folders import check_writable
    from gppo.run_core import EvaluationPlan, RunHooks, RunPlan, execute
    from gppo.run_folder import RESULT_FILES, RunFolder

    entry = get_algorithm(args.algo)
    budget = (
        Budget(args.steps, "steps") if args.steps is not None else Budget(args.episodes, "episodes")
    )
    perturbation = parse_perturbation(args.perturb)
    plan = RunPlan(
        args.algo,
        EnvSpec(args.env, perturbation, args.num_envs or entry.default_num_envs),
        args.seed,
        budget,
        EvaluationPlan(
            tuple(parse_perturbation(p) for p in (args.eval_perturb or [args.perturb])),
            args.eval_episodes,
            modes=("sampled",) if args.stochastic else ("mean",),
        ),
        {
            **preset_overrides(args.preset, args.algo, args.env),
            **_parse_overrides(args.set or []),
        },
        args.device,
        args.threads,
        args.arithmetic,
    )
    plan.check()  # everything, before training or writing anything
    out_dir = Path(args.out or f"runs/{args.algo}-{args.env}-{perturbation}-seed{args.seed}")
    check_writable(out_dir, "--out")
    folder = RunFolder(out_dir)
    earlier = [] if args.resume else folder.earlier_run()
    if earlier and not args.force:
        raise UsageError(
            f"--out {out_dir}: holds an earlier run ({', '.join(earlier)}): give another --out, "
            f"--resume {out_dir} to continue it, or --force to replace it"
        )
    resume_from = folder.load_state(f"--resume {args.resume}") if args.resume else None
    label = f"{args.algo} {plan.env.name} seed {args.seed}"
    where = f"from env step {resume_from['env_steps']:,} " if resume_from else ""
    out.print(f"training {label} for {budget} {where}-> {out_dir}")
    options = {name: getattr(args, name) for name in TRAIN_ARGS} | {"out": str(out_dir)}

    def save(state: dict[str, Any]) -> None:
        folder.save_state(state, options)

    checkpointing = Checkpointing(
        save if args.checkpoint_every else None, args.checkpoint_every or 1, 300.0, resume_from
    )
    if earlier:  # --force, every check passed: the earlier run's files go, nothing else
        folder.clear_earlier_run()
    output = execute(plan, RunHooks(progress=ProgressPrinter(label, budget)), checkpointing)
    for ev in output.evaluations:
        out.print(
            f"evaluation on {ev.env.name}: {ev.mean:.1f} +/- {ev.std:.1f} "
            f"over {len(ev.returns)} episodes"
        )
    folder.write_results(output)
    out.print(f"wrote {out_dir}/{', '.join(RESULT_FILES)}")
    return 0


def _spec(path: str) -> Any:
    """The study's spec. The file is read first, with YAML alone: a file that is missing, not
    a study file's shape or not YAML is one line before the engine is imported."""
    from gppo.study.study_file import read_study

    data, root = read_study(path)
    from gppo.study.spec import validate_study

    return validate_study(data, root, path)


def _load(path: str) -> tuple[Any, Any]:
    """The study's spec and plan."""
    spec = _spec(path)
    from gppo.study.plan import expand

    return spec, expand(spec)


def cmd_plan(args: argparse.Namespace) -> int:
    spec, plan = _load(args.study)
    from gppo.study.plan import plan_table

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
    spec, plan = _load(args.study)
    from gppo.study.plan import plan_table
    from gppo.study.runner import saved_steps, statuses

    states = statuses(spec, plan)
    out.print(plan_table(plan, states, saved_steps(spec, plan)))
    counts: dict[str, int] = {}
    for state in states.values():
        counts[state] = counts.get(state, 0) + 1
    out.print(", ".join(f"{n} {state}" for state, n in sorted(counts.items())))
    return 0


class LiveDisplay:
    """The runner's live view: counts of done/running/failed runs, each run's progress, ETA."""

    def __init__(self, names: Sequence[str]) -> None:
        from gppo.study.progress import StudyProgress

        self.tracker = StudyProgress(names)

    def __call__(self, event: Any) -> None:
        self.tracker.update(event)
        if event.kind == "ended" and event.outcome.status != "FINISHED":
            err.print(f"run {event.name} {event.outcome.status}: {event.outcome.error}")

    def render(self) -> Any:
        from rich.table import Table

        now = self.tracker.standing()
        eta = float("nan") if now.eta is None else now.eta
        table = Table(
            title=f"{now.finished} finished, {now.running} running, {now.failed} failed, "
            f"{now.remaining} queued of {now.total}; "
            f"elapsed {now.elapsed:.0f}s, ETA {eta:.0f}s"
        )
        table.add_column("running run")
        table.add_column("progress", justify="right")
        for name, done, total, fraction in self.tracker.running():
            table.add_row(name, f"{done:,}/{total:,} ({100 * fraction:.0f}%)")
        return table


def _watched() -> bool:
    """Whether stdout is a terminal, where someone watches a live display. Asked of the stream
    itself: rich counts FORCE_COLOR (set in many CI setups) as a terminal, and a live display
    written to a log file is a heap of cursor movements."""
    return sys.stdout.isatty()


def _duration(seconds: float | None) -> str:
    """``42s``, ``7m05s``, ``3h20m``, ``2d04h``; ``unknown`` for ``None``."""
    if seconds is None:
        return "unknown"
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def _status_line(now: Any, what: str) -> str:
    return (
        f"status: {now.finished} finished, {now.running} running, {now.failed} failed, "
        f"{now.remaining} remaining of {now.total} {what}; elapsed {_duration(now.elapsed)}, "
        f"ETA {_duration(now.eta)}"
    )


class PlainProgress:
    """The runner's progress as plain lines, for a stdout nobody watches live (a file, a pipe,
    CI): a line when a run starts, one when it ends, and :meth:`status` lines."""

    def __init__(self, names: Sequence[str]) -> None:
        from gppo.study.progress import StudyProgress

        self.tracker = StudyProgress(names)

    def __call__(self, event: Any) -> None:
        self.tracker.update(event)
        if event.kind == "started":
            out.print(f"started {event.name}")
        elif event.kind == "ended":
            outcome = event.outcome
            returns = ", ".join(f"{k} {v:.1f}" for k, v in outcome.final_returns.items())
            result = f", final return {returns}" if returns else ""
            error = f": {outcome.error}" if outcome.error else ""
            out.print(
                f"ended {outcome.name}: {outcome.status} in {_duration(outcome.seconds)}"
                f"{result}{error}"
            )

    def status(self) -> None:
        out.print(_status_line(self.tracker.standing(), "runs"))


def cmd_run(args: argparse.Namespace) -> int:
    spec, plan = _load(args.study)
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
    if _watched():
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
    from gppo.study.answer import answer_study  # the statistics: seconds to import

    answered = answer_study(spec, plan)
    if answered is not None:
        out.print(answered)
    return 1 if result.failed else 0


def _trial_line(event: Any) -> str:
    params = ", ".join(
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in event.params.items()
    )
    if event.state is None:
        return f"trial {event.number} started: {params}"
    if event.state == "EVALUATED":
        return f"  trial {event.number} {event.note}: {event.value:.4g}"
    value = "" if event.value is None else f" objective {event.value:.4g}"
    note = f" ({event.note})" if event.note else ""
    return f"trial {event.number} {event.state}{value} in {event.seconds:.0f}s{note}"


def cmd_tune(args: argparse.Namespace) -> int:
    spec = _spec(args.study)  # the study file's errors first, before Optuna is imported
    import optuna

    from gppo.study.progress import TuningProgress, every
    from gppo.study.tuning.export import export_best
    from gppo.study.tuning.figures import write_tuning_figures
    from gppo.study.tuning.job import tuning_job
    from gppo.study.tuning.runner import check_tuning, figures_folder, run_tuning
    from gppo.study.tuning.search import decoded_params, open_study

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial is ours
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
        out.print(_trial_line(event))

    def status() -> None:
        out.print(_status_line(progress.standing(), "trials"))

    # On a terminal the trial lines are the progress; elsewhere status lines come too.
    with nullcontext() if _watched() else every(args.status_interval, status):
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
    spec, plan = _load(args.study)
    from gppo.analysis.report import (
        DEFAULT_REPS,
        QUICK_REPS,
        EmptyStudyError,
        ReportOptions,
        check_output,
        write_report,
    )
    from gppo.analysis.settings import Settings
    from gppo.study.answer import publish_answer
    from gppo.study.results import load_results, resolve_store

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


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def _path(text: str) -> str:
    """A path as a shell would read it: ``~`` and ``~user`` expanded (a quoted ``~`` reaches
    the program as it is, and would otherwise become a folder named ``~``)."""
    return os.path.expanduser(text)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, 2**32), got {value}")
    return value


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``gppo-study: error: ...``) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        err.print(f"gppo-study: error: {message} (see {self.prog} --help)")
        sys.exit(2)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def _version() -> str:
    try:
        return metadata.version("gppo-study")
    except metadata.PackageNotFoundError:  # imported from a source tree that was never installed
        return "unknown (not installed)"


#: Seconds between status lines when stdout is not a terminal (``--status-interval``).
STATUS_INTERVAL_S = 60.0


def _add_status_interval(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--status-interval",
        type=_seconds,
        default=STATUS_INTERVAL_S,
        metavar="SECONDS",
        help="seconds between status lines (finished, running, failed, remaining, ETA) when "
        f"stdout is not a terminal (default {STATUS_INTERVAL_S:.0f})",
    )


def _add_arithmetic(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--arithmetic",
        choices=arithmetic.MODES,
        default="native",
        help="native: this CPU's fastest kernels, the same digits on the same CPU kind; "
        "portable: kernels every x86-64 CPU with AVX2 and FMA runs alike, one thread "
        "(default native; gppo.arithmetic)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="gppo-study", description=__doc__)
    parser.add_argument("--version", action="version", version=f"gppo-study {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    p = sub.add_parser("train", help="train one run and evaluate it")
    p.add_argument("--algo", help=f"one of {', '.join(sorted(CONFIGS))}")
    p.add_argument("--env", help="Gymnasium id, e.g. Walker2d-v5")
    p.add_argument("--seed", type=_seed, default=0)
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=_positive_int, help="budget in env steps")
    budget.add_argument("--episodes", type=_positive_int, help="budget in training episodes")
    p.add_argument("--perturb", default="nominal", help="training dynamics, e.g. gravity=0.5")
    p.add_argument(
        "--eval-perturb",
        action="append",
        help="evaluate on this variant too (repeatable; default: the training one)",
    )
    p.add_argument("--eval-episodes", type=_positive_int, default=100)
    p.add_argument("--stochastic", action="store_true", help="evaluate with sampled actions")
    p.add_argument("--num-envs", type=_positive_int, help="parallel envs (default per algorithm)")
    p.add_argument(
        "--preset",
        help="named hyperparameters per env, under --set: 'authors' runs gppo and ppo as the "
        "GPPO paper's code did",
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="hyperparameter override")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=_positive_int, default=1, help="torch threads (default 1)")
    _add_arithmetic(p)
    p.add_argument(
        "--out", type=_path, help="output folder (default runs/<algo>-<env>-<perturb>-seed<seed>)"
    )
    p.add_argument(
        "--checkpoint-every",
        type=_non_negative_int,
        default=50_000,
        metavar="N",
        help="save the resumable training state to OUT/state.pt every N env steps (and every "
        "5 minutes); 0: never (default 50000)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the earlier run whose results or saved state are in --out (without it, "
        "such a folder is refused)",
    )
    p.add_argument(
        "--resume",
        type=_path,
        metavar="DIR",
        help="continue the killed run whose --out folder is DIR, with its own options",
    )
    p.set_defaults(func=cmd_train)
    for name, func, what in (
        ("run", cmd_run, "run every unfinished run of a study"),
        ("plan", cmd_plan, "print a study's expanded grid"),
        ("status", cmd_status, "show a study's state from MLflow"),
    ):
        sp = sub.add_parser(name, help=what)
        sp.add_argument("study", type=_path, help="the study file (study.yaml)")
        if name == "run":
            sp.add_argument("--workers", type=_positive_int, help="override executor workers")
            _add_status_interval(sp)
        if name == "plan":
            sp.add_argument(
                "--estimate",
                action="store_true",
                help="also estimate CPU-hours and wall time from a short calibration run of "
                "each algorithm on each environment (seconds each, on this machine)",
            )
            sp.add_argument(
                "--workers", type=_positive_int, help="workers to schedule the estimate on"
            )
        sp.set_defaults(func=func)
    sp = sub.add_parser("tune", help="tune hyperparameters with Optuna (the tuning section)")
    sp.add_argument("study", type=_path, help="the study file (study.yaml) with a tuning section")
    sp.add_argument("--workers", type=_positive_int, default=1, help="trials run in parallel")
    sp.add_argument(
        "--storage",
        help="Optuna storage: a database URL or a journal file's path (default "
        "<output>/optuna.db, or <output>/optuna.journal for more than 2 workers)",
    )
    sp.add_argument(
        "--export", type=_path, metavar="PATH", help="write the best parameters to this file"
    )
    sp.add_argument("--force", action="store_true", help="let --export replace a file that exists")
    _add_status_interval(sp)
    sp.set_defaults(func=cmd_tune)
    sp = sub.add_parser("report", help="write a study's report: IQM tables, figures, report.html")
    sp.add_argument("study", type=_path, help="the study file (study.yaml)")
    sp.add_argument("--out", type=_path, help="report folder (default <output>/report)")
    reps = sp.add_mutually_exclusive_group()
    reps.add_argument("--reps", type=_positive_int, help="bootstrap resamples (default 50,000)")
    reps.add_argument("--quick", action="store_true", help="2,000 bootstrap resamples")
    sp.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default 0)")
    sp.add_argument(
        "--compare",
        default="auto",
        help="published values beside ours: paper, none, or auto (paper if it has the cells)",
    )
    sp.add_argument(
        "--store",
        type=_path,
        help="read this MLflow store instead (a copied study folder, its mlflow.db, or a URI)",
    )
    sp.set_defaults(func=cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gppo-study`` console script; returns the exit code."""
    # MLflow's INFO lines are database set-up chatter; its loggers are configured at import
    # (in worker processes too), which reads this variable.
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:  # usage errors and --help: return the code, do not raise
        return int(exit_.code or 0)
    # A command whose arithmetic differs from this process's restarts itself with the mode's
    # environment (gppo.arithmetic.enter); only as the console script, never inside a caller.
    args.may_restart = argv is None
    if argv is None:
        # SIGTERM unwinds as Ctrl-C does (gppo.errors.Terminated); only as the console script,
        # never in a caller's process, whose signals are its own.
        signal.signal(signal.SIGTERM, raise_terminated)
    try:
        return int(args.func(args))
    except UsageError as error:
        err.print(f"gppo-study: error: {redact(str(error))}")
        return 2
    except NumericalError as error:
        err.print(f"gppo-study: training failed: {redact(str(error))}")
        return 1
    except KeyboardInterrupt as interrupt:
        # A second Ctrl-C (or SIGTERM) while the interpreter shuts down would turn the exit into
        # a death by signal instead of code 130 (143): the first one has been heard.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if isinstance(interrupt, Terminated):
            err.print("gppo-study: terminated (SIGTERM)")
            return 143
        err.print("gppo-study: interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
