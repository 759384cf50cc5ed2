"""Create, resume and run tuning studies, on one machine or several.

Semantics (see ``docs/TUNING.md``):

- ``n_trials`` is the study's *total* target of finished trials, whichever worker or machine ran them: running the
  same command again after an interruption runs only the remainder. Finished = COMPLETE, PRUNED, or FAIL because the
  hyperparameters diverged (``user_attrs["diverged"]``). A trial whose worker died (killed, machine lost) is marked
  FAIL with ``user_attrs["interrupted"]`` and is *not* finished: its slot is run again by a fresh trial.
- Every worker records ``host`` (hostname + boot id), ``pid`` and a ``heartbeat`` time on its running trial. Before each
  trial a worker marks as interrupted every RUNNING trial whose worker is a dead process on this machine, or whose
  heartbeat is older than ``grace_period`` seconds (workers on other machines). RDB storages additionally get
  Optuna's own heartbeat (:func:`tuning.storage.resolve_storage`).
- A worker starts a trial only while finished + running trials are below the target, and a trial that finds itself
  beyond the target (two workers started at the same instant) gives its slot up (FAIL, ``user_attrs["surplus"]``,
  not counted), so the number of finished trials ends exactly at the target.
- ``workers=W`` runs W processes (spawn context, one torch thread each) on the same storage; several machines join
  by running the same command with the same ``--storage`` URL and ``--study`` name.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import math
import multiprocessing as mp
import os
import socket
import threading
import time
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from env import AeBSConfig
from sb3_hcmix.utils import exit_with_parent, set_torch_threads
from tuning.objective import Objective, TrialDiverged, TuneSettings, check_trial_hyperparams
from tuning.storage import describe_storage, resolve_storage

log = logging.getLogger("tuning")

#: Default root of the run directories (``<run_dir>/<study>/study.journal`` is the default storage).
DEFAULT_RUN_DIR = "runs/tune"
PRUNERS = ("median", "none")


class _SurplusTrial(Exception):
    """The study reached its target while this trial was being created."""


# ============================================================================================== identity
def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()[:8]
    except OSError:
        return "noboot"


HOST_ID = f"{socket.gethostname()}:{_boot_id()}"


def _pid_alive(pid: int) -> bool:
    """True when process ``pid`` of this machine exists and is not a zombie."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


# ============================================================================================== counting
def is_finished(trial: FrozenTrial) -> bool:
    """Counts towards the study's target: COMPLETE, PRUNED, or FAIL by divergence."""
    if trial.state in (TrialState.COMPLETE, TrialState.PRUNED):
        return True
    return trial.state == TrialState.FAIL and bool(trial.user_attrs.get("diverged"))


def finished_trials(study: optuna.Study) -> list[FrozenTrial]:
    return [t for t in study.get_trials(deepcopy=False) if is_finished(t)]


def _heartbeat_of(trial: FrozenTrial) -> float:
    hb = trial.user_attrs.get("heartbeat")
    if isinstance(hb, (int, float)):
        return float(hb)
    start = trial.datetime_start
    return start.timestamp() if start is not None else time.time()


def _stale_reason(trial: FrozenTrial, grace_period: float, now: float) -> str | None:
    host, pid = trial.user_attrs.get("host"), trial.user_attrs.get("pid")
    if host == HOST_ID and pid is not None and pid != os.getpid() and not _pid_alive(pid):
        return f"interrupted: worker pid {pid} on {host} is gone"
    age = now - _heartbeat_of(trial)
    if age > grace_period:
        return f"interrupted: no heartbeat from worker pid {pid} on {host} for {age:.0f} s (> {grace_period:g} s)"
    return None


def fail_stale_trials(study: optuna.Study, grace_period: float = 120.0) -> list[int]:
    """Mark RUNNING trials of dead workers FAIL (``fail_reason``, ``interrupted``); return their numbers."""
    failed = []
    now = time.time()
    storage = study._storage
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        reason = _stale_reason(trial, grace_period, now)
        if reason is None:
            continue
        try:
            storage.set_trial_user_attr(trial._trial_id, "fail_reason", reason)
            storage.set_trial_user_attr(trial._trial_id, "interrupted", True)
            storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
        except (optuna.exceptions.UpdateFinishedTrialError, RuntimeError):
            continue  # another worker got there first, or the worker finished it after all
        log.warning("trial %d marked FAIL (%s)", trial.number, reason)
        failed.append(trial.number)
    if isinstance(storage, optuna.storages.RDBStorage):  # Optuna's own heartbeat
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
    return failed


def _active_numbers(study: optuna.Study, grace_period: float) -> list[int]:
    """Trial numbers that hold a slot of the target: finished, or running with a live worker."""
    now = time.time()
    out = []
    for t in study.get_trials(deepcopy=False):
        if is_finished(t) or (t.state == TrialState.RUNNING and _stale_reason(t, grace_period, now) is None):
            out.append(t.number)
    return sorted(out)


# ============================================================================================== study
def default_study_name(algo: str, config: AeBSConfig) -> str:
    """``<algo>-default`` for the default config, else ``<algo>-<8 hex of the config>``."""
    if config == AeBSConfig():
        return f"{algo}-default"
    digest = hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:8]
    return f"{algo}-{digest}"


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"study name must be a non-empty string, got {name!r}")
    if any(c in name for c in "/\\") or name in (".", ".."):
        raise ValueError(f"study name must not contain path separators, got {name!r}")
    return name


def _make_pruner(pruner: str, settings: TuneSettings) -> optuna.pruners.BasePruner:
    if pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1)
    if pruner == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"pruner must be one of {list(PRUNERS)}, got {pruner!r}")


def _make_sampler(sampler_seed: int | None) -> optuna.samplers.BaseSampler:
    # every worker needs its own random stream, or parallel workers would sample the same start-up trials
    seed = None if sampler_seed is None else (int(sampler_seed) * 1_000_003 + os.getpid()) % (2**32)
    with warnings.catch_warnings():  # multivariate / constant_liar are "experimental" options
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=5, multivariate=True, constant_liar=True)


def open_study(
    settings: TuneSettings,
    storage: Any = None,
    study_name: str | None = None,
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    pruner: str = "median",
    sampler_seed: int | None = None,
    create: bool = True,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
) -> optuna.Study:
    """Create or load the study of ``settings``; a loaded study must have been created with the same settings.

    Raises:
        ValueError: on a settings mismatch, a bad storage argument, or (``create=False``) a missing study.
    """
    name = _check_name(study_name or default_study_name(settings.algo, settings.config))
    default_path = Path(run_dir) / name / "study.journal"
    if not create:
        # opening a journal creates the file: an --export-best of a missing study must leave nothing behind
        is_path = storage is None or (isinstance(storage, (str, os.PathLike)) and "://" not in os.fspath(storage))
        journal = default_path if storage is None else Path(os.fspath(storage)) if is_path else None
        if journal is not None and not journal.exists():
            raise ValueError(f"no study {name!r}: {describe_storage(storage, default_path)} does not exist")
    resolved = resolve_storage(storage, default_path, heartbeat_interval=heartbeat_interval, grace_period=grace_period)
    kwargs = dict(study_name=name, storage=resolved, pruner=_make_pruner(pruner, settings),
                  sampler=_make_sampler(sampler_seed))
    if create:
        study = optuna.create_study(direction="maximize", load_if_exists=True, **kwargs)
    else:
        try:
            study = optuna.load_study(**kwargs)
        except KeyError as exc:
            raise ValueError(f"no study {name!r} in {describe_storage(storage, default_path)}") from exc
    stored = study.user_attrs.get("settings")
    wanted = json.loads(json.dumps(settings.to_dict()))
    live = [t for t in study.get_trials(deepcopy=False) if is_finished(t) or t.state == TrialState.RUNNING]
    if stored is not None and stored != wanted and create and not live:
        # nothing finished or running under the stored settings (e.g. the first trial failed on a bad --set):
        # the corrected command takes the study over instead of being refused as "different settings"
        log.warning("study %r has no finished trial: its settings are replaced by the requested ones", name)
        stored = None
    if stored is None:
        study.set_user_attr("settings", wanted)
        study.set_user_attr("created", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    elif stored != wanted:
        diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
        raise ValueError(
            f"study {name!r} was created with different settings ({', '.join(diff)} differ): "
            f"stored {_pick(stored, diff)}, requested {_pick(wanted, diff)}; "
            "use the original options to resume it, or another --study name"
        )
    return study


def _pick(d: Mapping[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    out = {}
    for k in keys:
        v = d.get(k)
        if k == "config" and isinstance(v, dict):
            other = AeBSConfig().to_dict()
            v = {f: x for f, x in v.items() if other.get(f) != x} or "defaults"
        out[k] = v
    return out


def settings_of(study: optuna.Study) -> TuneSettings:
    """The :class:`TuneSettings` a study was created with."""
    stored = study.user_attrs.get("settings")
    if stored is None:
        raise ValueError(f"study {study.study_name!r} was not created by tuning.run_study (no 'settings' attribute)")
    return TuneSettings.from_dict(stored)


# ============================================================================================== worker
class _Heartbeat:
    """Record ``heartbeat`` (unix time) on the running trial every ``interval`` seconds, from a thread."""

    def __init__(self, study: optuna.Study, trial_id: int, interval: float) -> None:
        self._storage, self._trial_id, self._interval = study._storage, trial_id, interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="tuning-heartbeat")

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            try:
                self._storage.set_trial_user_attr(self._trial_id, "heartbeat", time.time())
            except Exception:  # noqa: BLE001 - the trial finished (or the storage hiccupped): stop quietly
                return

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


class _SlotObjective:
    """Wrap :class:`Objective`: register the worker on the trial, keep a heartbeat, give up surplus slots."""

    def __init__(self, study: optuna.Study, settings: TuneSettings, n_trials: int, heartbeat_interval: float,
                 grace_period: float) -> None:
        self.study, self.n_trials = study, n_trials
        self.heartbeat_interval, self.grace_period = heartbeat_interval, grace_period
        self.objective = Objective(settings)

    def __call__(self, trial: optuna.Trial) -> float:
        trial.set_user_attr("host", HOST_ID)
        trial.set_user_attr("pid", os.getpid())
        trial.set_user_attr("heartbeat", time.time())
        active = _active_numbers(self.study, self.grace_period)
        if trial.number not in active[: self.n_trials]:
            trial.set_user_attr("surplus", True)
            trial.set_user_attr("fail_reason", f"surplus: the study already has {self.n_trials} trials")
            raise _SurplusTrial(f"trial {trial.number} is beyond the target of {self.n_trials} trials")
        with _Heartbeat(self.study, trial._trial_id, self.heartbeat_interval):
            return self.objective(trial)


def _watch_parent(parent_pid: int) -> None:
    """Exit this worker process when the process that spawned it dies (a killed ``tune`` command)."""
    exit_with_parent(parent_pid)


def run_worker(
    settings: TuneSettings,
    n_trials: int,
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
) -> int:
    """Run trials of one study in this process until it has ``n_trials`` finished trials; return how many ran here.

    ``deadline`` (unix time): start no trial after it (the running one finishes).
    """
    set_torch_threads(torch_threads)
    if parent_pid is not None:
        _watch_parent(parent_pid)
    study = open_study(settings, storage, study_name, run_dir, pruner, sampler_seed, create=False,
                       heartbeat_interval=heartbeat_interval, grace_period=grace_period)
    objective = _SlotObjective(study, settings, n_trials, heartbeat_interval, grace_period)
    ran = 0
    while True:
        fail_stale_trials(study, grace_period)
        if len(_active_numbers(study, grace_period)) >= n_trials:
            break
        if deadline is not None and time.time() >= deadline:
            log.info("time budget spent: no new trial (the study resumes with the same command)")
            break
        study.optimize(objective, n_trials=1, catch=(TrialDiverged, _SurplusTrial))
        ran += 1
    return ran


def _worker_entry(kwargs: dict[str, Any]) -> None:
    optuna.logging.set_verbosity(kwargs.pop("optuna_verbosity", optuna.logging.INFO))
    run_worker(**kwargs)


# ============================================================================================== public API
def run_study(
    algo: str,
    config: AeBSConfig | None = None,
    *,
    n_trials: int,
    workers: int = 1,
    storage: Any = None,
    study_name: str | None = None,
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    space: str | None = None,
    timesteps: int = 3000,
    eval_freq: int = 1000,
    eval_episodes: int = 5,
    n_seeds: int = 2,
    seed: int = 0,
    fixed: Mapping[str, Any] | None = None,
    pruner: str = "median",
    sampler_seed: int | None = None,
    n_envs: int = 1,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
    torch_threads: int | None = 1,
    timeout: float | None = None,
) -> optuna.Study:
    """Tune ``algo`` on ``config``: run trials until the study has ``n_trials`` finished trials.

    Creates the study (or resumes it: the same arguments continue an interrupted study; completed trials are kept),
    then runs ``workers`` worker processes on its storage (``workers=1``: this process). Several machines share one
    study by calling this with the same database ``storage`` URL and ``study_name``.

    Args:
        algo: one of :data:`sb3_hcmix.algorithms.ALGOS`.
        config: the environment (default ``AeBSConfig()``).
        n_trials: the study's total target of finished trials (>= 1).
        workers: worker processes on this machine (>= 1).
        storage: ``None`` (a journal file ``<run_dir>/<study>/study.journal``), a journal/SQLite file path, or a
            database URL (``postgresql://…``, ``mysql://…``, ``sqlite:///…``).
        study_name: default :func:`default_study_name`.
        run_dir: root of the default storage.
        space: search space name (default: the algorithm's, :data:`tuning.spaces.SEARCH_SPACES`).
        timesteps, eval_freq, eval_episodes, n_seeds, seed, n_envs: the trial budget (:class:`TuneSettings`).
        fixed: hyperparameters pinned for every trial.
        pruner: ``"median"`` (MedianPruner on the periodic evaluations) or ``"none"``.
        sampler_seed: seed of the TPE sampler (mixed with each worker's pid).
        heartbeat_interval, grace_period: seconds; a RUNNING trial whose worker has been silent for
            ``grace_period`` is declared interrupted (a dead worker process on this machine is detected at once).
        torch_threads: torch threads per worker (1: ~10x faster than 2 on small machines).
        timeout: seconds; no worker starts a trial after that (running ones finish). The study stays resumable.

    Returns:
        The study (loaded in this process).

    Raises:
        ValueError: for invalid arguments (algorithm, budget, search space, storage, settings of an existing study).
    """
    if isinstance(n_trials, bool) or not isinstance(n_trials, int) or n_trials < 1:
        raise ValueError(f"n_trials must be an int >= 1, got {n_trials!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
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
    deadline = None if timeout is None else time.time() + float(timeout)
    settings = TuneSettings(
        algo=algo, config=AeBSConfig() if config is None else config, space=space, timesteps=timesteps,
        eval_freq=eval_freq, eval_episodes=eval_episodes, n_seeds=n_seeds, seed=seed, fixed=dict(fixed or {}),
        n_envs=n_envs,
    )
    check_trial_hyperparams(settings)  # a set that cannot build fails here, before the study stores anything
    study = open_study(settings, storage, study_name, run_dir, pruner, sampler_seed,
                       heartbeat_interval=heartbeat_interval, grace_period=grace_period)
    worker_kwargs = dict(
        settings=settings, n_trials=n_trials, storage=storage, study_name=study.study_name, run_dir=str(run_dir),
        pruner=pruner, sampler_seed=sampler_seed, heartbeat_interval=heartbeat_interval, grace_period=grace_period,
        torch_threads=torch_threads, deadline=deadline,
    )
    if workers == 1:
        run_worker(**worker_kwargs)
    else:
        ctx = mp.get_context("spawn")
        procs = []
        for _ in range(workers):
            kwargs = {**worker_kwargs, "parent_pid": os.getpid(),
                      "optuna_verbosity": optuna.logging.get_verbosity()}
            proc = ctx.Process(target=_worker_entry, args=(kwargs,), daemon=False)
            proc.start()
            procs.append(proc)
            time.sleep(0.2)  # stagger the first asks a little
        try:
            for proc in procs:
                proc.join()
        finally:
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()
                    proc.join(timeout=10)
        bad = [p.exitcode for p in procs if p.exitcode]
        if bad:
            raise RuntimeError(f"{len(bad)} of {workers} tuning workers failed (exit codes {bad}); see their logs")
    return optuna.load_study(study_name=study.study_name, storage=study._storage)


def study_summary(study: optuna.Study) -> dict[str, Any]:
    """Counts per state, the finished count and the best trial (JSON-friendly)."""
    trials = study.get_trials(deepcopy=False)
    counts: dict[str, int] = {}
    for t in trials:
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    out: dict[str, Any] = {"study": study.study_name, "states": counts, "finished": sum(map(is_finished, trials))}
    with contextlib.suppress(ValueError):
        best = study.best_trial
        out.update(best_trial=best.number, best_value=best.value, best_params=best.params)
    return out
