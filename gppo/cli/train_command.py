"""``gppo-study train``: one run trained and evaluated into a folder of files."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gppo import arithmetic
from gppo.cli.console import out
from gppo.cli.progress_lines import ProgressPrinter
from gppo.errors import UsageError


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are read as a study file reads them (data only, no tags,
    ``1e30`` a number as in YAML 1.2)."""
    from gppo.spec.study_file import StudyFileError, parse_yaml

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


#: The ``train`` options a resumed run takes from the run it continues (``train_args.json``).
TRAIN_ARGS = (
    "algo", "env", "seed", "steps", "episodes", "perturb", "eval_perturb", "eval_episodes",
    "stochastic", "num_envs", "set", "out", "checkpoint_every", "arithmetic",
)  # fmt: skip


def train_args(args: argparse.Namespace) -> argparse.Namespace:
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
    args = train_args(args)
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
        entry.make_config(
            {
                **preset_overrides(args.preset, args.algo, args.env),
                **parse_overrides(args.set or []),
            }
        ),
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
