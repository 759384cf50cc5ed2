"""Run tuning studies: worker processes on this machine, Ray tasks on a cluster, and what keeps their count exact
when workers die (the semantics are :mod:`tuning.study`'s docstring and docs/TUNING.md).

- :func:`run_study`: create or resume the study, then run ``workers`` workers (this process, spawned processes, or
  Ray tasks through :mod:`tuning.ray_workers`).
- :func:`run_worker`: one worker: fail the trials of dead workers (:func:`fail_stale_trials`), then one trial at a
  time until the target, the deadline or ``n_new_trials``.

:func:`run_study` takes any :class:`tuning.study.StudySettings` (``experiments.study.tune`` runs the AeBS ones). It
is over 80 lines for its signature and docstring (one keyword argument per ``tune`` option); its body is ~30.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import socket
import time
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from sb3_hcmix.utils import set_torch_threads
from tuning.objective import TrialDiverged
from tuning.processes import exit_with_parent, pid_alive
from tuning.storage import retry_stale_trial
from tuning.study import (
    DEFAULT_RUN_DIR,
    PRUNERS,
    StudySettings,
    check_sampler,
    finished_trials,
    is_finished,
    open_study,
)

log = logging.getLogger("tuning")


class _SurplusTrial(Exception):
    """The study reached its target while this trial was being created."""


# ============================================================================================== identity
def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()[:8]
    except OSError:
        return "noboot"


HOST_ID = f"{socket.gethostname()}:{_boot_id()}"


# ============================================================================================== dead workers
def _dead_local_worker(trial: FrozenTrial) -> str | None:
    """Why ``trial`` (RUNNING) has no worker any more, if its worker was a process of this machine that is gone."""
    host, pid = trial.user_attrs.get("host"), trial.user_attrs.get("pid")
    if host == HOST_ID and isinstance(pid, int) and pid != os.getpid() and not pid_alive(pid):
        return f"interrupted: worker pid {pid} on {host} is gone"
    return None


def fail_stale_trials(study: optuna.Study) -> list[int]:
    """Fail the RUNNING trials of dead workers and queue their hyperparameters again; return their numbers.

    RDB storages: Optuna's own ``fail_stale_trials`` (no heartbeat for ``grace_period``), whose storage callback
    retries them. Every storage: trials of dead worker processes of this machine (the journal storage has no trial
    heartbeat), marked ``interrupted`` with a ``fail_reason``, then retried the same way.
    """
    failed = []
    storage = study._storage
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        reason = _dead_local_worker(trial)
        if reason is None:
            continue
        try:
            storage.set_trial_user_attr(trial._trial_id, "fail_reason", reason)
            storage.set_trial_user_attr(trial._trial_id, "interrupted", True)
            storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        except (optuna.exceptions.UpdateFinishedTrialError, RuntimeError):
            continue  # another worker got there first (and retried it), or the worker finished it after all
        log.warning("trial %d marked FAIL (%s); its hyperparameters are queued again", trial.number, reason)
        retry_stale_trial(study, storage.get_trial(trial._trial_id))
        failed.append(trial.number)
    # Optuna's heartbeat (RDB storages, wrapped in Optuna's cache; it also runs before every trial of optimize)
    if callable(getattr(storage, "get_heartbeat_interval", None)) and storage.get_heartbeat_interval() is not None:
        running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        states = {t.number: t.state for t in study.get_trials(deepcopy=False)}
        failed += sorted(n for n in running if states[n] == TrialState.FAIL)
    return failed


def _active_numbers(study: optuna.Study) -> list[int]:
    """Trial numbers that hold a slot of the target: finished, or running (dead workers' trials were failed first)."""
    return sorted(t.number for t in study.get_trials(deepcopy=False)
                  if is_finished(t) or t.state == TrialState.RUNNING)


# ============================================================================================== worker
class _SlotObjective:
    """Wrap the study's :class:`~tuning.objective.Objective`: register the worker on the trial (host, pid), give up surplus slots.

    (Optuna's ``MaxTrialsCallback`` stops a study at a count of trials by state; the target here counts diverged FAIL
    trials and not interrupted ones, which states alone do not tell apart, and gives a surplus slot up exactly.)
    """

    def __init__(self, study: optuna.Study, settings: StudySettings, n_trials: int | None) -> None:
        self.study, self.n_trials = study, n_trials
        self.objective = settings.objective()

    def __call__(self, trial: optuna.Trial) -> float:
        trial.set_user_attr("host", HOST_ID)
        trial.set_user_attr("pid", os.getpid())
        active = _active_numbers(self.study)
        if self.n_trials is not None and trial.number not in active[: self.n_trials]:
            trial.set_user_attr("surplus", True)
            trial.set_user_attr("fail_reason", f"surplus: the study already has {self.n_trials} trials")
            raise _SurplusTrial(f"trial {trial.number} is beyond the target of {self.n_trials} trials")
        return self.objective(trial)  # Optuna's heartbeat thread runs meanwhile on an RDB storage


def _watch_parent(parent_pid: int) -> None:
    """Exit this worker process when the process that spawned it dies (a killed ``tune`` command)."""
    exit_with_parent(parent_pid)


def run_worker(
    settings: StudySettings,
    n_trials: int | None,
    storage: Any = None,
    study_name: str | None = None,
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    pruner: str = "median",
    sampler_seed: int | None = None,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
    torch_threads: int | None = 1,
    parent_pid: int | None = None,
    deadline: float | None = None,
    sampler: str = "tpe",
    n_startup_trials: int = 5,
    worker_index: int = 0,
    n_new_trials: int | None = None,
    started: Any = None,
    callbacks: Iterable[Any] = (),
) -> int:
    """Run trials of one study in this process until it has ``n_trials`` finished trials; return how many ran here.

    ``n_trials=None``: no total target. ``n_new_trials``: stop once this command started that many trials
    (``started``: a ``multiprocessing.Value`` shared by the command's workers; ``None``: this worker's own count).
    ``deadline`` (unix time): start no trial after it (the running one finishes). ``callbacks``: Optuna callbacks.
    """
    set_torch_threads(torch_threads)
    if parent_pid is not None:
        _watch_parent(parent_pid)
    study = open_study(settings, storage, study_name, run_dir, pruner, sampler_seed, create=False,
                       heartbeat_interval=heartbeat_interval, grace_period=grace_period, sampler=sampler,
                       n_startup_trials=n_startup_trials, worker_index=worker_index)
    objective = _SlotObjective(study, settings, n_trials)
    ran = 0
    while True:
        fail_stale_trials(study)
        if n_trials is not None and len(_active_numbers(study)) >= n_trials:
            break
        if deadline is not None and time.time() >= deadline:
            log.info("time budget spent: no new trial (the study resumes with the same command)")
            break
        if n_new_trials is not None and not _claim_new_trial(started, ran, n_new_trials):
            break
        study.optimize(objective, n_trials=1, catch=(TrialDiverged, _SurplusTrial), callbacks=list(callbacks))
        ran += 1
    return ran


def _claim_new_trial(started: Any, ran: int, n_new_trials: int) -> bool:
    """Take one of the command's ``n_new_trials`` slots; False when they are all taken."""
    if started is None:
        return ran < n_new_trials
    with started.get_lock():
        if started.value >= n_new_trials:
            return False
        started.value += 1
        return True


def _worker_entry(kwargs: dict[str, Any]) -> None:
    optuna.logging.set_verbosity(kwargs.pop("optuna_verbosity", optuna.logging.INFO))
    run_worker(**kwargs)


class StudyProgress:
    """A tqdm bar of the study's finished trials with the best value so far (``progress=None``: on a terminal only,
    ``False``: none). One worker feeds it as an Optuna callback; with several, the parent reads the storage."""

    def __init__(self, study: optuna.Study, n_trials: int | None, n_new_trials: int | None,
                 progress: bool | None) -> None:
        self.study, self.bar = study, None
        if progress is False:
            return
        from tqdm.auto import tqdm

        done = len(finished_trials(study))
        total = n_trials if n_new_trials is None else (
            done + n_new_trials if n_trials is None else min(n_trials, done + n_new_trials))
        bar = tqdm(total=total, initial=min(done, total), desc=study.study_name, unit="trial", dynamic_ncols=True,
                   disable=None if progress is None else False)
        if not bar.disable:
            self.bar = bar
            self.refresh()

    def callback(self, study: optuna.Study, trial: FrozenTrial) -> None:
        self._show(study)

    def refresh(self) -> None:
        self._show(self.study)

    def _show(self, study: optuna.Study) -> None:
        if self.bar is None:
            return
        trials = study.get_trials(deepcopy=False)
        self.bar.n = min(sum(map(is_finished, trials)), self.bar.total)
        values = [t.value for t in trials if t.state == TrialState.COMPLETE and t.value is not None]
        if values:
            name = (study.metric_names or ["objective"])[0]  # the AeBS studies': deployment_ee_mbit_per_j
            self.bar.set_postfix_str(f"best {name} {max(values):.4f}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _run_local_workers(worker_kwargs: dict[str, Any], workers: int, bar: StudyProgress) -> None:
    """``workers`` spawned processes on this machine, each :func:`run_worker`; they end with this process."""
    ctx = mp.get_context("spawn")
    started = ctx.Value("i", 0)  # trials this command started, shared by its workers (n_new_trials)
    procs = []
    for index in range(workers):
        kwargs = {**worker_kwargs, "parent_pid": os.getpid(), "worker_index": index, "started": started,
                  "optuna_verbosity": optuna.logging.get_verbosity()}
        proc = ctx.Process(target=_worker_entry, args=(kwargs,), daemon=False)
        proc.start()
        procs.append(proc)
        time.sleep(0.2)  # stagger the first asks a little
    try:
        for proc in procs:
            while proc.is_alive():
                proc.join(timeout=2.0)
                bar.refresh()
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=10)
    bad = [p.exitcode for p in procs if p.exitcode]
    if bad:
        raise RuntimeError(f"{len(bad)} of {workers} tuning workers failed (exit codes {bad}); see their logs")


def _run_ray_workers(study: optuna.Study, worker_kwargs: dict[str, Any], workers: int, address: str,
                     bar: StudyProgress) -> None:
    """``workers`` Ray tasks, each :func:`run_worker`. A process-shared counter cannot cross machines, so
    ``n_new_trials`` becomes a target: the finished and running trials now plus ``n_new_trials``."""
    from tuning.ray_workers import run_workers_on_ray

    kwargs = dict(worker_kwargs)
    n_new = kwargs.pop("n_new_trials")
    if n_new is not None:
        target = len(_active_numbers(study)) + n_new
        kwargs["n_trials"] = target if kwargs["n_trials"] is None else min(kwargs["n_trials"], target)
    per_worker = [{**kwargs, "n_new_trials": None, "worker_index": index,
                   "optuna_verbosity": optuna.logging.get_verbosity()} for index in range(workers)]
    run_workers_on_ray(_worker_entry, per_worker, address, bar.refresh)


# ============================================================================================== public API
def _check_run_arguments(*, n_trials: Any, n_new_trials: Any, n_startup_trials: Any, sampler_seed: Any, sampler: str,
                         workers: Any, ray_address: str | None, storage: Any, heartbeat_interval: Any,
                         grace_period: Any, pruner: str, timeout: Any) -> None:
    """:func:`run_study`'s arguments, each a ValueError naming it (before anything is created)."""
    if n_trials is None and n_new_trials is None:
        raise ValueError("n_trials (the study's total) or n_new_trials (trials of this call) is required")
    for name, value in (("n_trials", n_trials), ("n_new_trials", n_new_trials)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    if isinstance(n_startup_trials, bool) or not isinstance(n_startup_trials, int) or n_startup_trials < 0:
        raise ValueError(f"n_startup_trials must be an int >= 0, got {n_startup_trials!r}")
    if sampler_seed is not None and (isinstance(sampler_seed, bool) or not isinstance(sampler_seed, int)
                                     or sampler_seed < 0):
        raise ValueError(f"sampler_seed must be an int >= 0 or None, got {sampler_seed!r}")
    check_sampler(sampler)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if ray_address is not None:
        from tuning.cluster import check_reachable
        from tuning.ray_workers import check_cluster_storage

        check_cluster_storage(storage)
        check_reachable(address=ray_address)  # ValueError / ClusterError before the study is touched
    for name, value in (("heartbeat_interval", heartbeat_interval), ("grace_period", grace_period)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
            raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    if grace_period <= heartbeat_interval:
        raise ValueError(f"grace_period ({grace_period}) must exceed heartbeat_interval ({heartbeat_interval})")
    if pruner not in PRUNERS:
        raise ValueError(f"pruner must be one of {list(PRUNERS)}, got {pruner!r}")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not math.isfinite(timeout) or timeout <= 0):  # nan would never expire
        raise ValueError(f"timeout must be a finite positive number of seconds or None, got {timeout!r}")


def run_study(
    settings: StudySettings,
    *,
    n_trials: int | None = None,
    n_new_trials: int | None = None,
    workers: int = 1,
    storage: Any = None,
    study_name: str | None = None,
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    pruner: str = "median",
    sampler_seed: int | None = None,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
    torch_threads: int | None = 1,
    timeout: float | None = None,
    sampler: str = "tpe",
    n_startup_trials: int = 5,
    progress: bool | None = False,
    ray_address: str | None = None,
) -> optuna.Study:
    """Run trials of the study of ``settings`` until it has ``n_trials`` finished trials.

    Creates the study (or resumes it: the same arguments continue an interrupted study; completed trials are kept),
    then runs ``workers`` worker processes on its storage (``workers=1``: this process). Several machines share one
    study by calling this with the same database ``storage`` URL and ``study_name``.

    Args:
        settings: what the study optimises (:class:`tuning.study.StudySettings`; ``settings.check()`` runs first).
        n_trials: the study's total target of finished trials (>= 1; ``--max-trials``), or ``None``.
        n_new_trials: trials this call starts at most (``--n-trials``), or ``None``; at least one of the two.
        workers: worker processes on this machine (>= 1).
        storage: ``None`` (a journal file ``<run_dir>/<study>/study.journal``), a journal/SQLite file path, or a
            database URL (``postgresql://…``, ``mysql://…``, ``sqlite:///…``).
        study_name: default ``settings.default_study_name()``.
        run_dir: root of the default storage.
        pruner: one of :data:`PRUNERS` (on the periodic evaluations).
        sampler_seed: seed of the sampler: one worker on a new study proposes the same trials for the same seed
            (:func:`worker_seed`); several workers get different streams, and which worker runs which trial
            depends on timing, so a several-worker study is not reproducible trial by trial.
        sampler: one of :data:`SAMPLERS`.
        n_startup_trials: random trials before TPE / CMA-ES model the results (and before median pruning).
        heartbeat_interval, grace_period: seconds, of Optuna's heartbeat on an RDB storage: a RUNNING trial whose
            worker has been silent for ``grace_period`` is failed and retried. A dead worker process of this machine
            is detected at once on every storage (the journal file has no heartbeat).
        torch_threads: torch threads per worker (1: ~10x faster than 2 on small machines).
        timeout: seconds; no worker starts a trial after that (running ones finish). The study stays resumable.
        progress: a bar of finished trials and the best value (``None``: only on a terminal).
        ray_address: ``HOST:PORT`` of a Ray cluster: the ``workers`` run as Ray tasks on its nodes
            (:mod:`tuning.ray_workers`; ``storage`` must be a PostgreSQL / MySQL URL). ``n_new_trials`` then means:
            until the study has that many more finished trials than when the call started.

    Returns:
        The study (loaded in this process).

    Raises:
        ValueError: for invalid arguments (the settings, storage, settings of an existing study).
    """
    _check_run_arguments(n_trials=n_trials, n_new_trials=n_new_trials, n_startup_trials=n_startup_trials,
                         sampler_seed=sampler_seed, sampler=sampler, workers=workers, ray_address=ray_address,
                         storage=storage, heartbeat_interval=heartbeat_interval, grace_period=grace_period,
                         pruner=pruner, timeout=timeout)
    deadline = None if timeout is None else time.time() + float(timeout)
    settings.check()  # a set that cannot build fails here, before the study stores anything
    study = open_study(settings, storage, study_name, run_dir, pruner, sampler_seed,
                       heartbeat_interval=heartbeat_interval, grace_period=grace_period, sampler=sampler,
                       n_startup_trials=n_startup_trials)
    worker_kwargs = dict(
        settings=settings, n_trials=n_trials, storage=storage, study_name=study.study_name, run_dir=str(run_dir),
        pruner=pruner, sampler_seed=sampler_seed, heartbeat_interval=heartbeat_interval, grace_period=grace_period,
        torch_threads=torch_threads, deadline=deadline, sampler=sampler, n_startup_trials=n_startup_trials,
        n_new_trials=n_new_trials,
    )
    bar = StudyProgress(study, n_trials, n_new_trials, progress)
    try:
        if ray_address is not None:
            _run_ray_workers(study, worker_kwargs, workers, ray_address, bar)
        elif workers == 1:
            run_worker(**worker_kwargs, callbacks=[bar.callback])
        else:
            _run_local_workers(worker_kwargs, workers, bar)
    finally:
        bar.close()
    return optuna.load_study(study_name=study.study_name, storage=study._storage)
