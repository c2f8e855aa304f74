"""Hyperparameter tuning with Optuna on the study's engine, MLflow store and study file (issue 5).

``run_tuning`` runs the trials still missing from the study's ``tuning`` section:

- **Storage.** An Optuna RDB study (sqlite ``<output>/optuna.db`` by default, any SQLAlchemy
  URL by option) named after the study, the algorithm, the env and a hash of everything that
  decides a trial's score, so rerunning ``tune`` resumes it, and changing the space or the
  budget starts a new one instead of mixing incomparable trials. ``trials`` counts across
  reruns: COMPLETE, PRUNED and failed-by-an-error trials use the budget; trials failed because
  their process died (no heartbeat) or was interrupted do not, so they are run again.
- **Heartbeats.** Each running trial records a heartbeat every :data:`HEARTBEAT_S` seconds; on
  resume, trials whose heartbeat stopped (a ``kill -9``, a lost machine) are failed, not left
  RUNNING (Optuna's ``fail_stale_trials``), and their MLflow runs marked FAILED.
- **Workers.** ``workers`` processes share the storage. A file lock around "count the trials,
  create the next" keeps the total exact, and each trial's sampler is seeded by the sampler
  seed and the trial's number, so one worker with the same seed and budget always suggests the
  same sequence, and a resumed run does not repeat the suggestions of the first.
- **Pruning.** The study's periodic evaluations (``evaluation.every``) are the intermediate
  values: the k-th periodic evaluation of a trial, counted across its seeds in order, is
  pruning step k. A pruned trial stops training at once.
- **MLflow.** A parent run (``gppo.role=tuning``) in the study's experiment, and one nested run
  per trial (``gppo.role=trial``) with the suggested parameters, the intermediate values, each
  seed's final return, the objective and the trial's state (COMPLETE, PRUNED, FAIL) as a tag.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import multiprocessing
import os
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, Trial, TrialState

from gppo.algorithms import Progress, train
from gppo.envs.make import EnvSpec
from gppo.envs.perturbations import parse_perturbation
from gppo.errors import UsageError
from gppo.evaluation import evaluate
from gppo.study.cell import EVAL_SEED_OFFSET, flatten, package_versions
from gppo.study.executors import init_worker, interrupt_pool, worker_queue
from gppo.study.plan import canonical_json
from gppo.study.runner import git_provenance
from gppo.study.spec import EvaluationSpec, StudySpec
from gppo.study.tracking import TAG_PREFIX, MetricBuffer, Store, shared_store
from gppo.study.tuning_spec import CategoricalParam, FloatParam, IntParam, TuningSpec

log = logging.getLogger(__name__)

#: Seconds between a running trial's heartbeats, and without one before it counts as dead.
HEARTBEAT_S, GRACE_S = 2, 6
ROLE = f"{TAG_PREFIX}role"
TRIAL_STATE = f"{TAG_PREFIX}trial_state"
#: Trials that used the budget. FAIL counts only when the objective raised (an error that would
#: repeat); a dead or interrupted process's trial is run again.
_USED = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
#: How a trial's Optuna state shows as an MLflow run status.
_MLFLOW_STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}


@dataclass(frozen=True)
class TuningJob:
    """Everything a tuning worker needs (picklable: it travels to worker processes).

    Attributes:
        study: the study's name (its MLflow experiment).
        tuning: the ``tuning`` section.
        base: the overrides every trial starts from (the study's own for that algorithm/env).
        evaluation: final and periodic evaluation settings (the study's ``evaluation``).
        storage: the Optuna storage URL.
        tracking_uri: the MLflow store.
        output: the study's folder (locks, default storage, report figures).
    """

    study: str
    tuning: TuningSpec
    base: Mapping[str, Any]
    evaluation: EvaluationSpec
    storage: str
    tracking_uri: str
    output: Path

    @property
    def num_envs(self) -> int:
        from gppo.algorithms.registry import get_algorithm

        return self.tuning.num_envs or get_algorithm(self.tuning.algorithm).default_num_envs

    def identity(self) -> dict[str, Any]:
        """What decides a trial's score, as JSON data (hashed into the Optuna study's name).

        Left out on purpose: the trial count (raising it continues the search), the sampler and
        pruner (how the search proceeds, not what a trial means), storage and workers.
        """
        t = self.tuning
        return {
            "algorithm": t.algorithm,
            "env": t.env,
            "perturbation": t.perturbation,
            "num_envs": self.num_envs,
            "budget": {"amount": t.budget.amount, "unit": t.budget.unit},
            "seeds": list(t.seeds),
            "base": dict(self.base),
            "space": {k: v.model_dump(mode="json") for k, v in t.space.items()},
            "objective": t.objective,
            "evaluate": list(t.evaluate),
            "evaluation": self.evaluation.model_dump(mode="json"),
        }

    @property
    def optuna_name(self) -> str:
        """``<study>/<algorithm>/<env>/<hash>``: one Optuna study per distinct search."""
        digest = hashlib.sha256(canonical_json(self.identity()).encode()).hexdigest()[:12]
        return f"{self.study}/{self.tuning.algorithm}/{self.tuning.env}/{digest}"


def tuning_job(spec: StudySpec, storage: str | None = None) -> TuningJob:
    """The study's tuning job; ``storage`` overrides the study file's (and the default)."""
    if spec.tuning is None:
        raise UsageError(f"study {spec.name!r} has no tuning section (see studies/tuning.yaml)")
    output = Path(spec.output).resolve()
    url = storage or spec.tuning.storage or f"sqlite:///{(output / 'optuna.db').as_posix()}"
    if "://" not in url:
        raise UsageError(f"--storage {url!r} is not a SQLAlchemy URL (sqlite:///path/optuna.db)")
    return TuningJob(
        spec.name,
        spec.tuning,
        spec.tuning_base(),
        spec.evaluation,
        url,
        spec.tracking_uri,
        output,
    )


# ---------------------------------------------------------------------------------------------
# Optuna: storage, sampler, pruner, search space
# ---------------------------------------------------------------------------------------------


def open_study(job: TuningJob) -> optuna.Study:
    """The job's Optuna study, created on first use, with heartbeats on (sqlite or any RDB)."""
    if job.storage.startswith("sqlite:///"):
        Path(job.storage.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    try:
        with warnings.catch_warnings():
            # Heartbeats have been "experimental" since Optuna 2.9; they are what fails the
            # trials of a dead process, so we rely on them (pinned in constraints.txt).
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            storage = optuna.storages.RDBStorage(
                job.storage, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S
            )
    except Exception as err:  # a bad URL or an unreachable database: say which
        raise UsageError(f"cannot open the Optuna storage {job.storage!r}: {err}") from None
    return optuna.create_study(
        study_name=job.optuna_name,
        storage=storage,
        direction="maximize",
        pruner=make_pruner(job),
        load_if_exists=True,
    )


def make_sampler(tuning: TuningSpec, trial_number: int) -> optuna.samplers.BaseSampler:
    """The sampler that proposes trial ``trial_number``: seeded by the sampler seed and the
    number, so suggestions depend only on them and the trials already finished."""
    seed = int(np.random.SeedSequence([tuning.sampler.seed, trial_number]).generate_state(1)[0])
    if tuning.sampler.kind == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=tuning.sampler.startup_trials)


def make_pruner(job: TuningJob) -> optuna.pruners.BasePruner:
    """The pruner the study file asks for."""
    spec = job.tuning.pruner
    if spec.kind == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=spec.startup_trials, n_warmup_steps=spec.warmup_evaluations
        )
    if spec.kind == "successive_halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if spec.kind == "hyperband":
        return optuna.pruners.HyperbandPruner()
    return optuna.pruners.NopPruner()


def _encoded(param: CategoricalParam) -> bool:
    # Optuna's categorical choices must be None, bool, int, float or str: lists (network
    # widths) are suggested as their JSON text and decoded.
    return any(not (c is None or isinstance(c, bool | int | float | str)) for c in param.choices)


def suggest(trial: Trial, name: str, param: FloatParam | IntParam | CategoricalParam) -> Any:
    """Ask ``trial`` for a value of ``name`` from its declared range or choices."""
    if isinstance(param, FloatParam):
        step = None if param.step is None else float(param.step)
        return trial.suggest_float(name, param.low, param.high, log=param.log, step=step)
    if isinstance(param, IntParam):
        return trial.suggest_int(name, param.low, param.high, log=param.log, step=param.step)
    if _encoded(param):
        text = trial.suggest_categorical(name, [json.dumps(c) for c in param.choices])
        return json.loads(str(text))
    return trial.suggest_categorical(name, list(param.choices))


def decoded_params(tuning: TuningSpec, params: Mapping[str, Any]) -> dict[str, Any]:
    """A trial's parameters as config values (JSON-encoded choices decoded)."""
    out = {}
    for name, value in params.items():
        param = tuning.space.get(name)
        encoded = isinstance(param, CategoricalParam) and _encoded(param)
        out[name] = json.loads(value) if encoded else value
    return out


def _encoded_start(tuning: TuningSpec, start: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for name, value in start.items():
        param = tuning.space[name]
        encoded = isinstance(param, CategoricalParam) and _encoded(param)
        out[name] = json.dumps(value) if encoded else value
    return out


def counts_toward_budget(trial: FrozenTrial) -> bool:
    """Whether ``trial`` used the trial budget (see :data:`_USED`)."""
    return trial.state in _USED or (trial.state == TrialState.FAIL and "error" in trial.user_attrs)


def score(finals: Sequence[float], objective: str) -> float:
    """A trial's objective from its seeds' final returns: their mean, or their interquartile
    mean (the middle 50%, as rliable's IQM: ``floor(n/4)`` dropped at each end)."""
    values = np.sort(np.asarray(finals, dtype=np.float64))
    if objective == "iqm":
        cut = len(values) // 4
        values = values[cut : len(values) - cut]
    return float(values.mean())


# ---------------------------------------------------------------------------------------------
# One trial
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialEvent:
    """A trial started (``state`` None) or ended (COMPLETE, PRUNED, FAIL), for progress."""

    number: int
    params: Mapping[str, Any]
    state: str | None = None
    value: float | None = None
    seconds: float = 0.0
    note: str = ""


EventSink = Callable[[TrialEvent], None]


@dataclass(frozen=True)
class TrialContext:
    """Where trials are recorded: the MLflow store, experiment and the tuning's parent run."""

    uri: str
    experiment_id: str
    parent_run_id: str
    provenance: Mapping[str, str]


class _PruningReporter:
    """Training callback: every ``evaluation.every`` env steps, evaluate on the objective's
    dynamics, report the value to Optuna as the trial's next pruning step (counted across its
    seeds), and stop training if the pruner says so."""

    def __init__(self, job: TuningJob, trial: Trial, buffer: MetricBuffer) -> None:
        self.job, self.trial, self.buffer = job, trial, buffer
        self.every = job.evaluation.every
        self.step, self.seed, self.next_at = 0, 0, 0

    def start_seed(self, seed: int) -> _PruningReporter:
        """Reset the schedule for the next seed's training; the steps go on counting."""
        self.seed, self.next_at = seed, self.every or 0
        return self

    def __call__(self, progress: Progress, /) -> None:
        if not self.every or progress.agent is None or progress.env_steps < self.next_at:
            return
        self.next_at = progress.env_steps + self.every
        value = _evaluate(
            self.job, progress.agent, self.seed, self.job.evaluation.periodic_episodes
        )
        self.trial.report(value, self.step)
        self.buffer.add("trial/intermediate", value, self.step)
        self.buffer.add(f"seed:{self.seed}/eval_return", value, progress.env_steps)
        self.step += 1
        if self.trial.should_prune():
            raise optuna.TrialPruned(
                f"evaluation {self.step} (seed {self.seed}, {progress.env_steps} steps): "
                f"{value:.4g}"
            )


def _evaluate(job: TuningJob, agent: Any, seed: int, episodes: int) -> float:
    """Mean evaluation return over the objective's dynamics."""
    returns = [
        evaluate(
            agent,
            EnvSpec(job.tuning.env, parse_perturbation(text), job.num_envs),
            episodes,
            job.evaluation.deterministic,
            seed=seed + EVAL_SEED_OFFSET,
        ).mean
        for text in job.tuning.evaluate
    ]
    return float(np.mean(returns))


def run_trial(job: TuningJob, context: TrialContext, trial: Trial, events: EventSink) -> float:
    """Train and score one trial on each of its seeds, recording it in its MLflow run."""
    started = time.perf_counter()
    params = {name: suggest(trial, name, p) for name, p in job.tuning.space.items()}
    events(TrialEvent(trial.number, params))
    store = shared_store(context.uri)
    tags = {
        "mlflow.parentRunId": context.parent_run_id,
        ROLE: "trial",
        f"{TAG_PREFIX}trial": str(trial.number),
        f"{TAG_PREFIX}optuna_study": job.optuna_name,
        f"{TAG_PREFIX}algorithm": job.tuning.algorithm,
        f"{TAG_PREFIX}env": job.tuning.env,
        **{f"{TAG_PREFIX}{k}": v for k, v in context.provenance.items()},
    }
    run = store.call(
        store.client.create_run,
        context.experiment_id,
        tags=tags,
        run_name=f"trial-{trial.number:03d}",
    )
    run_id = run.info.run_id
    trial.set_user_attr("mlflow_run_id", run_id)
    store.log_batch(run_id, params=params)
    buffer = MetricBuffer(store, run_id)
    reporter = _PruningReporter(job, trial, buffer)
    env = EnvSpec(job.tuning.env, parse_perturbation(job.tuning.perturbation), job.num_envs)
    state, status, note, value = "FAIL", "FAILED", "", None
    try:
        finals = []
        for seed in job.tuning.seeds:
            overrides = {**job.base, **params}
            _, result = train(
                job.tuning.algorithm,
                env,
                seed,
                job.tuning.budget,
                overrides,
                reporter.start_seed(seed),
            )
            final = _evaluate(job, result.agent, seed, job.evaluation.episodes)
            finals.append(final)
            buffer.add(f"seed:{seed}/final_return", final, len(finals))
        value = score(finals, job.tuning.objective)
        buffer.add("objective", value, 0)
        state, status = "COMPLETE", "FINISHED"
        return value
    except optuna.TrialPruned as pruned:
        state, status, note = "PRUNED", "KILLED", f"pruned at {pruned}"
        raise
    except KeyboardInterrupt:
        state, status, note = "FAIL", "KILLED", "interrupted"
        raise
    except Exception as err:  # recorded, then Optuna marks the trial FAIL
        note = f"{type(err).__name__}: {err}"
        trial.set_user_attr("error", note)
        store.call(store.client.log_text, run_id, traceback.format_exc(), "traceback.txt")
        raise
    finally:
        try:
            buffer.close()
        finally:
            store.call(store.client.set_tag, run_id, TRIAL_STATE, state)
            store.call(store.client.set_terminated, run_id, status)
            seconds = time.perf_counter() - started
            events(TrialEvent(trial.number, params, state, value, seconds, note))


# ---------------------------------------------------------------------------------------------
# Workers
# ---------------------------------------------------------------------------------------------


@contextmanager
def _file_lock(path: Path, blocking: bool = True) -> Iterator[IO[str]]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a+") as handle:
        flags = fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB)
        try:
            fcntl.flock(handle, flags)
        except BlockingIOError:
            raise UsageError(f"{path.parent}: another gppo-study tune holds this study") from None
        try:
            yield handle
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def used_trials(study: optuna.Study) -> int:
    """Trials that count toward the budget (see :func:`counts_toward_budget`)."""
    return sum(counts_toward_budget(t) for t in study.get_trials(deepcopy=False))


class _CreationLock:
    """An exclusive file lock held from "count the trials" until the next trial exists."""

    def __init__(self, path: Path) -> None:
        self.handle = path.open("a+")
        fcntl.flock(self.handle, fcntl.LOCK_EX)

    def release(self) -> None:
        if not self.handle.closed:
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()


def work(job: TuningJob, context: TrialContext, events: EventSink) -> int:
    """One worker: run trials until the study has ``trials`` of them; returns how many it ran.

    Counting the trials and creating the next one happen under a file lock shared by all the
    job's workers, released as soon as the trial exists (it then counts as RUNNING).
    """
    study = open_study(job)
    ran = 0
    while True:
        lock = _CreationLock(job.output / ".tune-trials.lock")
        try:
            if used_trials(study) >= job.tuning.trials:
                return ran
            study.sampler = make_sampler(job.tuning, len(study.get_trials(deepcopy=False)))

            def objective(trial: Trial, lock: _CreationLock = lock) -> float:
                lock.release()
                return run_trial(job, context, trial, events)

            # catch: a failing trial is recorded FAIL and the search goes on.
            study.optimize(objective, n_trials=1, catch=(Exception,), gc_after_trial=False)
            ran += 1
        finally:
            lock.release()


def _worker(job: TuningJob, context: TrialContext) -> int:
    """A spawned worker process: events into the parent's queue."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    queue = worker_queue()
    return work(job, context, queue.put)


def _run_workers(job: TuningJob, context: TrialContext, workers: int, events: EventSink) -> None:
    ctx = multiprocessing.get_context("spawn")
    updates = ctx.Queue()
    pool = ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=init_worker, initargs=(updates,)
    )
    pending: set[Future[int]] = {pool.submit(_worker, job, context) for _ in range(workers)}

    def drain() -> None:
        while not updates.empty():
            events(updates.get())

    try:
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            drain()
            for future in done:
                future.result()
    except BaseException:
        interrupt_pool(pool)
        raise
    pool.shutdown()
    time.sleep(0.1)  # the queue's feeder thread may still be flushing the last events
    drain()


# ---------------------------------------------------------------------------------------------
# The job
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuningResult:
    """How the search stands after a ``tune`` call."""

    optuna_name: str
    storage: str
    trials: list[FrozenTrial]
    ran: int
    recovered: int

    @property
    def best(self) -> FrozenTrial | None:
        done = [t for t in self.trials if t.state == TrialState.COMPLETE and t.value is not None]
        return max(done, key=lambda t: (t.value, -t.number)) if done else None


def _parent_run(
    store: Store, experiment_id: str, job: TuningJob, provenance: Mapping[str, str]
) -> str:
    found = store.runs(
        experiment_id,
        f"tags.`{ROLE}` = 'tuning' and tags.`{TAG_PREFIX}optuna_study` = '{job.optuna_name}'",
    )
    if found:
        run_id = str(found[0].info.run_id)
        store.call(store.client.update_run, run_id, "RUNNING")
        return run_id
    tags = {
        ROLE: "tuning",
        f"{TAG_PREFIX}optuna_study": job.optuna_name,
        f"{TAG_PREFIX}optuna_storage": job.storage,
        f"{TAG_PREFIX}algorithm": job.tuning.algorithm,
        f"{TAG_PREFIX}env": job.tuning.env,
        **{f"{TAG_PREFIX}{k}": v for k, v in provenance.items()},
        **{f"{TAG_PREFIX}version.{k}": v for k, v in package_versions().items()},
    }
    name = f"tune/{job.tuning.algorithm}/{job.tuning.env}"
    run = store.call(store.client.create_run, experiment_id, tags=tags, run_name=name)
    store.log_batch(run.info.run_id, params=flatten("", job.identity()))
    store.call(
        store.client.log_text, run.info.run_id, json.dumps(job.identity(), indent=2), "tuning.json"
    )
    return str(run.info.run_id)


def recover_stale(study: optuna.Study, store: Store, wait_s: float = GRACE_S + HEARTBEAT_S) -> int:
    """Fail trials left RUNNING by a dead process and mark their MLflow runs FAILED.

    A trial's heartbeat must be older than the grace period before Optuna fails it, so this
    waits up to ``wait_s`` for recently killed ones; trials still beating belong to live
    workers elsewhere and are left alone. Returns how many trials were failed.
    """

    def running() -> list[FrozenTrial]:
        return [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]

    before = {t.number for t in running()}
    deadline = time.monotonic() + (wait_s if before else 0)
    while True:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        if not running() or time.monotonic() >= deadline:
            break
        time.sleep(0.5)
    failed = [
        t
        for t in study.get_trials(deepcopy=False)
        if t.number in before and t.state == TrialState.FAIL
    ]
    for trial in failed:
        run_id = trial.user_attrs.get("mlflow_run_id")
        if run_id:
            store.call(store.client.set_tag, run_id, TRIAL_STATE, "FAIL")
            store.call(store.client.set_terminated, run_id, "FAILED")
    return len(failed)


def run_tuning(job: TuningJob, workers: int = 1, events: EventSink | None = None) -> TuningResult:
    """Run the trials the job still lacks (see the module docstring); returns where it stands.

    Raises:
        UsageError: another ``tune`` holds the study, or the storage cannot be opened.
    """
    sink = events or (lambda event: None)
    with _file_lock(job.output / ".tuner.lock", blocking=False):
        study = open_study(job)
        if not study.get_trials(deepcopy=False):
            for start in job.tuning.start_from:
                study.enqueue_trial(_encoded_start(job.tuning, start), skip_if_exists=True)
        store = Store(job.tracking_uri)
        local = job.tracking_uri.startswith("sqlite:")
        artifacts = (job.output / "artifacts").as_uri() if local else None
        experiment_id = store.experiment(job.study, artifacts)
        provenance = {**git_provenance(), "study": job.study}
        parent = _parent_run(store, experiment_id, job, provenance)
        recovered = recover_stale(study, store)
        before = used_trials(study)
        context = TrialContext(store.uri, experiment_id, parent, provenance)
        status = "KILLED"
        try:
            if workers <= 1:
                work(job, context, sink)
            else:
                _run_workers(job, context, workers, sink)
            status = "FINISHED"
        finally:
            store.call(store.client.set_terminated, parent, status)
        trials = study.get_trials()
        return TuningResult(
            job.optuna_name, job.storage, trials, used_trials(study) - before, recovered
        )


def export_best(result: TuningResult, job: TuningJob, path: Path) -> FrozenTrial:
    """Write the best trial's parameters as an overrides file a study can ``include``.

    The file holds the algorithm and the tuned parameters (written atomically); an algorithm
    entry ``{name: ppo, include: best.yaml}`` then trains with them.

    Raises:
        UsageError: no trial has completed yet.
    """
    import yaml

    best = result.best
    if best is None:
        raise UsageError(f"{job.optuna_name}: no trial has completed yet, nothing to export")
    params = decoded_params(job.tuning, best.params)
    header = (
        f"# Best parameters found by gppo-study tune: trial {best.number} of Optuna study\n"
        f"# {job.optuna_name!r} ({job.storage}), objective ({job.tuning.objective} final return\n"
        f"# over seeds {list(job.tuning.seeds)}) {best.value:.6g}.\n"
        f"# Use it in a study file: algorithms: [{{name: {job.tuning.algorithm}, include: "
        f"{path.name}}}]\n"
    )
    body = yaml.safe_dump({"algorithm": job.tuning.algorithm, "overrides": params}, sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(header + body, encoding="utf-8")
    os.replace(tmp, path)
    return best
