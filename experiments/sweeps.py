"""The paper's figure sweeps, and the work queue that runs them (locally or across machines).

Run budgets (``quick``, ``paper``) are :mod:`experiments.budgets`.

Figures (:data:`FIGURES`): fig3 number of UEs, fig4 number of AeBSs (8–14), fig5 channel scenario x number of
AeBSs, fig6 number of beams, fig7 mean transmit power; each with the paper's four algorithms.

Work queue (:func:`run_jobs`):

- without ``storage``: unfinished jobs run in this process (``workers=1``) or in a spawn-context
  ``ProcessPoolExecutor`` of ``workers`` processes (one torch thread each);
- with ``storage`` (an Optuna storage URL or file, :func:`tuning.storage.resolve_storage`, the engine of the tuning
  studies): a study named after the sweep holds one trial per job (``user_attrs["run_key"]``). Every worker, on any
  machine, claims the next WAITING trial (Optuna's own atomic WAITING -> RUNNING transition, so each trial goes to
  exactly one worker), runs it, and tells COMPLETE with the run's metrics in ``user_attrs["result"]``. A worker that
  dies leaves its trial RUNNING; the next worker that looks marks it FAIL (same host: its pid is gone; any host: no
  heartbeat for ``stale_after_s``) and re-enqueues the run if its directory lacks ``done.json``. Every worker waits
  until the whole sweep is complete, so each machine ends with the full table.

Shared filesystem or not: run directories are written under the output directory of the machine that ran them. With a
shared filesystem (NFS, ...) every machine sees every run. Without one, each machine keeps the runs it did, and the
table / plots are built from the metrics copied into the storage (``user_attrs["result"]``): tables, curves and bars
are complete on every machine, only the ``model.zip`` files stay where they were trained.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from env import AeBSConfig
from experiments.runs import (
    EvalSettings,
    Job,
    ReferenceSettings,
    ReferenceSpec,
    TrainSpec,
    _hostname,
    content_hash,
    execute_job,
    is_done,
    job_cost,
    job_from_dict,
    load_result,
    pid_alive,
)


# ============================================================================================== figures
@dataclass(frozen=True)
class Figure:
    """One of the paper's result figures: which config field it sweeps and what it plots.

    Attributes:
        name: ``fig3`` ... ``fig7``.
        title: the paper's caption.
        x_field: AeBSConfig field on the x axis.
        x_label: axis label.
        x_values: the sweep.
        series_field: a second swept field drawn as separate lines (fig5: the channel scenario), or None.
        series_values: its values.
        panels: metrics of the panels, in the paper's order (``ee``, ``capacity``, ``energy``).
    """

    name: str
    title: str
    x_field: str
    x_label: str
    x_values: tuple[Any, ...]
    series_field: str | None = None
    series_values: tuple[Any, ...] = ()
    panels: tuple[str, ...] = ("ee",)

    def settings(self, base: Mapping[str, Any]) -> list[dict[str, Any]]:
        """The config overrides of every point of the sweep (series-major order), on top of ``base``."""
        series = self.series_values if self.series_field else (None,)
        out = []
        for s in series:
            for x in self.x_values:
                d = dict(base)
                d[self.x_field] = x
                if self.series_field:
                    d[self.series_field] = s
                out.append(d)
        return out


FIGURES: dict[str, Figure] = {
    "fig3": Figure("fig3", "Network performance vs number of UEs", "n_ues", "Number of UEs",
                   (50, 75, 100, 150, 200), panels=("ee", "capacity", "energy")),
    "fig4": Figure("fig4", "Network performance vs number of AeBSs", "n_aebs", "Number of AeBSs",
                   (8, 10, 12, 14), panels=("ee", "capacity", "energy")),
    "fig5": Figure("fig5", "Energy efficiency vs number of AeBSs under different channel conditions", "n_aebs",
                   "Number of AeBSs", (8, 10, 12, 14), series_field="scenario",
                   series_values=("suburban", "urban", "highrise_urban")),
    "fig6": Figure("fig6", "Energy efficiency vs number of mmWave beams", "n_beams", "Number of beams N_b",
                   (1, 2, 4, 6, 8, 10)),
    "fig7": Figure("fig7", "Energy efficiency vs mean transmit power", "tx_power_mean_w",
                   "Mean transmit power (W)", (10.0, 15.0, 20.0, 25.0, 30.0)),
}


# ============================================================================================== job lists
@dataclass
class Sweep:
    """The jobs of one command: train runs and the reference files of their settings."""

    name: str
    train: list[TrainSpec] = field(default_factory=list)
    references: dict[str, ReferenceSpec] = field(default_factory=dict)  #: by setting slug

    @property
    def jobs(self) -> list[Job]:
        """Every job, each key once (settings shared by several figures are run once)."""
        seen: dict[str, Job] = {}
        for job in [*self.references.values(), *self.train]:
            seen.setdefault(job.key, job)
        return list(seen.values())

    def add_setting(
        self,
        config: Mapping[str, Any],
        algos: Sequence[str],
        seeds: Sequence[int],
        timesteps: int,
        hyperparams: Mapping[str, dict[str, Any]],
        hyperparams_source: str,
        eval_settings: EvalSettings,
        reference_settings: ReferenceSettings,
    ) -> None:
        cfg = AeBSConfig.from_dict(dict(config)).to_dict()  # validates and fills every field
        ref = ReferenceSpec(config=cfg, eval=eval_settings, references=reference_settings)
        self.references.setdefault(ref.setting, ref)
        # A setting shared by several figures is added once per figure: keep each run once, or the tables would
        # count one seed several times (and report a zero-width interval).
        known = {spec.key for spec in self.train}
        for algo in algos:
            for seed in seeds:
                spec = TrainSpec(algo=algo, config=cfg, hyperparams=hyperparams[algo],
                                 hyperparams_source=hyperparams_source, timesteps=int(timesteps), seed=int(seed),
                                 eval=eval_settings)
                if spec.key not in known:
                    known.add(spec.key)
                    self.train.append(spec)


def study_name_for(sweep: Sweep) -> str:
    """A deterministic study name: the same command on every machine joins the same study."""
    return f"sb3-hcmix-{sweep.name}-{content_hash(sorted(j.key for j in sweep.jobs), 10)}"


# ============================================================================================== execution report
@dataclass
class QueueReport:
    """What :func:`run_jobs` did."""

    total: int = 0
    skipped: int = 0  #: already finished before the command started
    ran: int = 0  #: executed by this command (this machine)
    failures: list[tuple[str, str]] = field(default_factory=list)  #: (key, error)
    remote_results: dict[str, dict[str, Any]] = field(default_factory=dict)  #: key -> metrics from the storage
    wall_s: float = 0.0


#: Set in a pool worker once it was interrupted: it then refuses the jobs still queued for it, instead of
#: starting a new run for each of them (the pool's worker loop catches the KeyboardInterrupt and goes on).
_INTERRUPTED = False
#: Whether a pool worker is inside a job (an interrupt then cleans the job up; an idle worker just exits).
_IN_JOB = False


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or another signal) raised as KeyboardInterrupt; the command exits with ``128 + signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.signum = signum


def exit_status(exc: KeyboardInterrupt) -> int:
    """The shell's exit status of an interrupt: 130 for Ctrl-C (SIGINT), 143 for SIGTERM."""
    import signal

    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def sigterm_as_interrupt() -> Any:
    """Make SIGTERM (``kill``, batch schedulers) raise KeyboardInterrupt, so that the same cleanup runs as on Ctrl-C.

    Returns the previous handler (``None`` if nothing was changed: not the main thread).
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum: int, frame: Any) -> None:
        raise Interrupted(signum)

    try:
        return signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):
        return None


def _worker_signal(signum: int, frame: Any) -> None:
    """SIGINT / SIGTERM in a pool worker: interrupt the running job once (its cleanup must not be interrupted
    again: Ctrl-C on a terminal reaches the worker directly *and* through the parent); an idle worker has nothing to
    clean up and exits quietly (a KeyboardInterrupt in the pool's queue read would print a traceback)."""
    global _INTERRUPTED
    if _INTERRUPTED:
        return
    if not _IN_JOB:
        os._exit(128 + signum)
    _INTERRUPTED = True
    raise KeyboardInterrupt(f"signal {signum}")


def _worker_init() -> None:
    """Process-pool initializer: one torch thread per worker (2 threads made each op ~10x slower on 2 cores);
    interrupts handled by :func:`_worker_signal`; the worker ends with its parent, even after ``kill -9``."""
    import signal

    from sb3_hcmix.utils import exit_with_parent, set_torch_threads

    set_torch_threads(None)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _worker_signal)
    exit_with_parent(os.getppid(), grace_s=10.0)


@contextlib.contextmanager
def _in_job():
    global _IN_JOB
    _IN_JOB = True
    try:
        yield
    finally:
        _IN_JOB = False


def _run_job_dict(job_dict: dict[str, Any], root: str) -> dict[str, Any]:
    """Pool entry point (module level, picklable): run one job and return a small status."""
    global _INTERRUPTED
    if _INTERRUPTED:
        raise KeyboardInterrupt("this worker was interrupted")
    job = job_from_dict(job_dict)
    t0 = time.perf_counter()
    try:
        with _in_job():
            result = execute_job(job, root)
    except KeyboardInterrupt:
        _INTERRUPTED = True
        raise
    return {"key": job.key, "skipped": bool(result.get("skipped")), "wall_s": time.perf_counter() - t0}


def _progress_bar(total: int, desc: str, enabled: bool | None):
    """A tqdm bar over runs; ``enabled=None`` shows it only on a terminal (tqdm's ``disable=None``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=None if enabled is None else not enabled,
                dynamic_ncols=True)


def run_jobs(
    jobs: Sequence[Job],
    root: str | os.PathLike[str],
    *,
    workers: int = 1,
    storage: str | None = None,
    study_name: str | None = None,
    progress: bool | None = None,
    stale_after_s: float = 600.0,
    poll_s: float = 5.0,
    log: Callable[[str], None] = print,
) -> QueueReport:
    """Run every unfinished job of ``jobs`` under ``root``; finished ones are skipped (resume).

    Args:
        jobs: train runs and reference files.
        root: output directory (``<root>/<job.key>``).
        workers: parallel worker processes on this machine (each with one torch thread).
        storage: Optuna storage (URL or file) to share the jobs with workers on other machines; ``None``: local.
        study_name: study of the storage (default: derived from the job keys).
        progress: show progress bars.
        stale_after_s: storage mode: a RUNNING trial whose heartbeat is older than this is considered dead.
        poll_s: storage mode: seconds between looks at the queue while other workers finish.
        log: where status lines go.

    Returns:
        :class:`QueueReport`; failed jobs are listed there (the others still ran).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if storage is not None:
        report = _run_with_storage(jobs, root, workers=workers, storage=storage,
                                   study_name=study_name or f"sb3-hcmix-{content_hash(sorted(j.key for j in jobs), 10)}",
                                   progress=progress, stale_after_s=stale_after_s, poll_s=poll_s, log=log)
    else:
        report = _run_local(jobs, root, workers=workers, progress=progress, log=log)
    report.wall_s = time.perf_counter() - t0
    return report


def _run_local(jobs: Sequence[Job], root: Path, *, workers: int, progress: bool | None,
               log: Callable[[str], None]) -> QueueReport:
    report = QueueReport(total=len(jobs))
    pending = [j for j in jobs if not is_done(root / j.key)]
    report.skipped = len(jobs) - len(pending)
    if report.skipped:
        log(f"{report.skipped} of {len(jobs)} jobs already finished (skipped)")
    if not pending:
        return report
    if workers > 1:
        # longest first: the pool's last job is then a short one, so workers finish together
        pending.sort(key=job_cost, reverse=True)
    with _progress_bar(len(pending), "runs", progress) as bar:
        if workers == 1:
            for job in pending:
                bar.set_postfix_str(_job_label(job))
                try:
                    execute_job(job, root, progress=progress)
                    report.ran += 1
                except Exception as exc:  # keep going: one failed run must not lose the others
                    report.failures.append((job.key, f"{type(exc).__name__}: {exc}"))
                    log(f"FAILED {job.key}: {type(exc).__name__}: {exc}")
                bar.update(1)
            return report
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
            futures = {pool.submit(_run_job_dict, j.to_dict(), str(root)): j for j in pending}
            try:
                remaining = set(futures)
                while remaining:
                    done, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                    for fut in done:
                        job = futures[fut]
                        try:
                            fut.result()
                            report.ran += 1
                        except Exception as exc:
                            report.failures.append((job.key, f"{type(exc).__name__}: {exc}"))
                            log(f"FAILED {job.key}: {type(exc).__name__}: {exc}")
                        bar.set_postfix_str(_job_label(job))
                        bar.update(1)
            except KeyboardInterrupt:
                _interrupt_pool(pool)
                raise
    return report


def _interrupt_pool(pool: ProcessPoolExecutor) -> None:
    """Ctrl-C: cancel queued jobs and pass SIGINT on to the workers.

    On a terminal the workers got the SIGINT already (same process group); when only this process was signalled
    they would otherwise finish their current run before the pool's exit returns. Interrupted workers remove their
    temp directories on the way out, and finished runs are untouched either way.
    """
    import signal

    # read before shutdown(), which sets the (private, but stable since Python 3.8) _processes to None
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGINT)


def _job_label(job: Job) -> str:
    if isinstance(job, TrainSpec):
        return f"{job.algo} seed {job.seed}"
    return "references"


# ============================================================================================== Optuna work queue
class OptunaQueue:
    """A work queue of run keys on an Optuna storage (module docstring).

    Args:
        storage: storage URL / file (:func:`tuning.storage.resolve_storage`).
        study_name: the study holding the queue.
        default_path: journal file used when ``storage`` is None.
        stale_after_s: heartbeat age after which another host's RUNNING trial counts as dead.
    """

    HEARTBEAT_S = 20.0

    def __init__(self, storage: str | None, study_name: str, default_path: str | os.PathLike[str],
                 stale_after_s: float = 600.0) -> None:
        import optuna

        from tuning.storage import resolve_storage

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self._optuna = optuna
        self.storage = resolve_storage(storage, default_path)
        self.study_name = study_name
        self.study = optuna.create_study(study_name=study_name, storage=self.storage, load_if_exists=True,
                                         direction="maximize")
        self.study_id = self.storage.get_study_id_from_name(study_name)
        self.stale_after_s = float(stale_after_s)
        self.host = _hostname()

    # ---------------------------------------------------------------- state
    def trials(self, states: tuple | None = None) -> list[Any]:
        return self.storage.get_all_trials(self.study_id, deepcopy=False, states=states)

    def _trial_id(self, trial: Any) -> int:
        return self.storage.get_trial_id_from_study_id_trial_number(self.study_id, trial.number)

    def by_key(self) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for t in self.trials():
            key = t.user_attrs.get("run_key")
            if key is not None:
                out.setdefault(key, []).append(t)
        return out

    def completed_results(self) -> dict[str, dict[str, Any]]:
        """key -> the metrics stored with the COMPLETE trial (what a machine without the run directory uses)."""
        TS = self._optuna.trial.TrialState
        out: dict[str, dict[str, Any]] = {}
        for t in self.trials(states=(TS.COMPLETE,)):
            key, result = t.user_attrs.get("run_key"), t.user_attrs.get("result")
            if key is not None and isinstance(result, dict):
                out.setdefault(key, result)
        return out

    # ---------------------------------------------------------------- maintenance
    def recover_stale(self) -> int:
        """Mark RUNNING trials of dead workers FAIL; return how many."""
        TS = self._optuna.trial.TrialState
        now, n = time.time(), 0
        for t in self.trials(states=(TS.RUNNING,)):
            claimants = _claimants(t.user_attrs)
            beat = t.user_attrs.get("heartbeat")
            if beat is None and t.datetime_start is not None:
                beat = t.datetime_start.timestamp()
            # dead at once if every worker that tried to claim it ran here and is gone; otherwise (another host
            # may own it) only once its heartbeat is older than stale_after_s
            all_gone_here = bool(claimants) and all(h == self.host and not pid_alive(p) for h, p in claimants)
            dead = all_gone_here or (beat is not None and now - float(beat) > self.stale_after_s)
            if not dead:
                continue
            tid = self._trial_id(t)
            with contextlib.suppress(Exception):  # another worker may have done it first
                self.storage.set_trial_user_attr(tid, "fail_reason", "worker died (stale heartbeat or dead pid)")
                self.storage.set_trial_state_values(tid, TS.FAIL)
                n += 1
        return n

    def enqueue_missing(self, jobs: Iterable[Job], root: Path, max_errors: int = 2) -> int:
        """Enqueue every job that is neither finished nor queued nor running; return how many were enqueued.

        A job whose runs raised ``max_errors`` times is not enqueued again (its error is deterministic).
        """
        TS = self._optuna.trial.TrialState
        by_key = self.by_key()
        n = 0
        for job in jobs:
            trials = by_key.get(job.key, [])
            if any(t.state == TS.COMPLETE for t in trials):
                continue
            # a live trial first: its worker may have written done.json and not yet told the storage, and it will
            # (or, if it died, recover_stale marks it FAIL and the next call records the finished run)
            if any(t.state in (TS.WAITING, TS.RUNNING) for t in trials):
                continue
            if is_done(root / job.key):
                # finished here, but its worker died before telling the storage: record it now, so that machines
                # without this directory still get its metrics
                self.record_finished(job, load_result(root / job.key))
                continue
            errors = sum(1 for t in trials if t.state == TS.FAIL and "error" in t.user_attrs)
            if errors >= max_errors:
                continue
            self.study.enqueue_trial({}, user_attrs={"run_key": job.key, "kind": job.kind})
            n += 1
        return n

    def record_finished(self, job: Job, result: dict[str, Any]) -> None:
        """Add a COMPLETE trial holding the result of a job that finished outside the queue's bookkeeping."""
        trial = self._optuna.trial.create_trial(
            state=self._optuna.trial.TrialState.COMPLETE, value=_result_value(result),
            user_attrs={"run_key": job.key, "kind": job.kind, "result": _slim_result(result),
                        "recorded_by": self.host},
        )
        self.study.add_trial(trial)

    def pending(self, jobs: Iterable[Job], root: Path, max_errors: int = 2) -> tuple[int, int]:
        """(jobs not finished anywhere, of which RUNNING now) -- jobs failed ``max_errors`` times count as done."""
        TS = self._optuna.trial.TrialState
        by_key = self.by_key()
        not_done = running = 0
        for job in jobs:
            trials = by_key.get(job.key, [])
            if any(t.state == TS.COMPLETE for t in trials) or is_done(root / job.key):
                continue
            if sum(1 for t in trials if t.state == TS.FAIL and "error" in t.user_attrs) >= max_errors:
                continue
            not_done += 1
            running += any(t.state == TS.RUNNING for t in trials)
        return not_done, running

    # ---------------------------------------------------------------- claiming
    def claim(self) -> tuple[int, int, str] | None:
        """Take the next WAITING trial: ``(trial_id, number, run_key)``, or None if none is waiting.

        The WAITING -> RUNNING transition is atomic in the storage (the same call Optuna's ``ask`` uses), so two
        workers never get the same trial. Should two trials hold the same key (two machines enqueued it at the same
        moment), the later claimer sees the earlier RUNNING / COMPLETE one and drops its own.
        """
        TS = self._optuna.trial.TrialState
        for t in self.trials(states=(TS.WAITING,)):
            tid = self._trial_id(t)
            # who is claiming, written *before* the claim: a worker killed right after the claim is then
            # recognisable as dead (its pid is gone) instead of only after stale_after_s
            with contextlib.suppress(Exception):
                self.storage.set_trial_user_attr(tid, f"{_CLAIMANT}{self.host}:{os.getpid()}", time.time())
            try:
                if not self.storage.set_trial_state_values(tid, TS.RUNNING):
                    continue
            except self._optuna.exceptions.UpdateFinishedTrialError:
                continue
            key = t.user_attrs.get("run_key")
            self.storage.set_trial_user_attr(tid, "worker_host", self.host)
            self.storage.set_trial_user_attr(tid, "worker_pid", os.getpid())
            self.storage.set_trial_user_attr(tid, "heartbeat", time.time())
            if key is None or self._is_duplicate(key, t.number):
                self.storage.set_trial_user_attr(tid, "skipped", "duplicate of another trial of the same run")
                self.storage.set_trial_state_values(tid, TS.PRUNED)
                continue
            return tid, t.number, key
        return None

    def _is_duplicate(self, key: str, number: int) -> bool:
        TS = self._optuna.trial.TrialState
        mine = None
        others = []
        for t in self.by_key().get(key, []):
            if t.number == number:
                mine = t
            elif t.state in (TS.RUNNING, TS.COMPLETE):
                others.append(t)
        if mine is None or mine.datetime_start is None:
            return False
        for t in others:
            if t.state == TS.COMPLETE:
                return True
            if t.datetime_start is not None and (t.datetime_start, t.number) < (mine.datetime_start, number):
                return True
        return False

    @contextlib.contextmanager
    def heartbeat(self, trial_id: int):
        """Refresh ``user_attrs["heartbeat"]`` every :attr:`HEARTBEAT_S` seconds while the body runs."""
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(self.HEARTBEAT_S):
                with contextlib.suppress(Exception):  # a storage hiccup must not kill the run
                    self.storage.set_trial_user_attr(trial_id, "heartbeat", time.time())

        thread = threading.Thread(target=beat, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=5)

    def complete(self, trial_id: int, number: int, result: dict[str, Any], value: float) -> None:
        self.storage.set_trial_user_attr(trial_id, "result", _slim_result(result))
        self.study.tell(number, value if math.isfinite(value) else 0.0)

    def fail(self, trial_id: int, number: int, error: str, deterministic: bool = True) -> None:
        """Mark a claimed trial FAIL; ``deterministic`` failures (exceptions) count towards ``max_errors``."""
        TS = self._optuna.trial.TrialState
        with contextlib.suppress(Exception):
            self.storage.set_trial_user_attr(trial_id, "error" if deterministic else "fail_reason", error[:2000])
        with contextlib.suppress(Exception):  # e.g. another worker already marked it stale
            self.study.tell(number, state=TS.FAIL)


_CLAIMANT = "claimant:"


def _claimants(user_attrs: Mapping[str, Any]) -> list[tuple[str, int]]:
    """(host, pid) of every worker that tried to claim a trial (``claimant:<host>:<pid>`` user attributes)."""
    out = []
    for key in user_attrs:
        if key.startswith(_CLAIMANT):
            host, _, pid = key[len(_CLAIMANT):].rpartition(":")
            if pid.isdigit():
                out.append((host, int(pid)))
    host, pid = user_attrs.get("worker_host"), user_attrs.get("worker_pid")
    if isinstance(host, str) and isinstance(pid, int) and (host, pid) not in out:
        out.append((host, pid))
    return out


def _slim_result(result: dict[str, Any]) -> dict[str, Any]:
    """The metrics as stored in the trial (JSON; without flags of this process)."""
    return {k: v for k, v in result.items() if k != "skipped"}


def _result_value(result: dict[str, Any]) -> float:
    try:
        return float(result["evaluation"]["summary"]["deployment_ee_mbit_per_j"]["mean"])
    except (KeyError, TypeError, ValueError):
        return 0.0


def storage_worker(job_dicts: Sequence[dict[str, Any]], root: str, storage: str | None, study_name: str,
                   stale_after_s: float = 600.0, poll_s: float = 5.0, progress: bool | None = False) -> dict[str, Any]:
    """One worker of the Optuna queue: claim, run, tell, until no job of the sweep is left anywhere.

    Module-level so that it can be the target of a spawned process. Returns counts (ran, failures).
    """
    from sb3_hcmix.utils import set_torch_threads

    set_torch_threads(None)  # in a pool, _worker_init did the rest; in this process, the CLI's handlers stay
    with _in_job():  # the whole loop: an interrupt marks the claimed trial failed on the way out
        return _storage_worker_loop(job_dicts, root, storage, study_name, stale_after_s, poll_s, progress)


def _storage_worker_loop(job_dicts: Sequence[dict[str, Any]], root: str, storage: str | None, study_name: str,
                         stale_after_s: float, poll_s: float, progress: bool | None) -> dict[str, Any]:
    jobs = [job_from_dict(d) for d in job_dicts]
    by_key = {j.key: j for j in jobs}
    root_path = Path(root)
    queue = OptunaQueue(storage, study_name, root_path / "queue.journal", stale_after_s=stale_after_s)
    ran, failures = 0, []
    while True:
        claimed = queue.claim()
        if claimed is None:
            queue.recover_stale()
            if queue.enqueue_missing(jobs, root_path):
                continue
            not_done, _running = queue.pending(jobs, root_path)
            if not_done == 0:
                break
            time.sleep(poll_s)  # others are still running: wait, they may die and their runs come back
            continue
        trial_id, number, key = claimed
        job = by_key.get(key)
        if job is None:  # a trial of another version of this sweep: not ours to run
            queue.fail(trial_id, number, f"unknown run key {key!r} for this command")
            continue
        try:
            with queue.heartbeat(trial_id):
                result = execute_job(job, root_path, progress=progress)
        except KeyboardInterrupt:
            # not the run's fault: FAIL without an "error", so the next worker re-enqueues it at once
            queue.fail(trial_id, number, "interrupted", deterministic=False)
            raise
        except Exception as exc:
            failures.append((key, f"{type(exc).__name__}: {exc}"))
            queue.fail(trial_id, number, f"{type(exc).__name__}: {exc}")
            continue
        # the metrics (or reference EEs) go into the storage too: machines without this run directory need them
        queue.complete(trial_id, number, result, _result_value(result))
        ran += 0 if result.get("skipped") else 1
    return {"ran": ran, "failures": failures}


def _storage_worker_entry(kwargs: dict[str, Any]) -> dict[str, Any]:
    return storage_worker(**kwargs)


def _run_with_storage(jobs: Sequence[Job], root: Path, *, workers: int, storage: str, study_name: str,
                      progress: bool | None, stale_after_s: float, poll_s: float,
                      log: Callable[[str], None]) -> QueueReport:
    report = QueueReport(total=len(jobs))
    queue = OptunaQueue(storage, study_name, root / "queue.journal", stale_after_s=stale_after_s)
    recovered = queue.recover_stale()
    if recovered:
        log(f"{recovered} run(s) of dead workers re-queued")
    enqueued = queue.enqueue_missing(jobs, root)
    not_done, running = queue.pending(jobs, root)
    report.skipped = len(jobs) - not_done
    log(f"work queue: study {study_name!r}: {len(jobs)} jobs, {report.skipped} finished, {running} running "
        f"elsewhere, {enqueued} newly queued")
    kwargs = dict(job_dicts=[j.to_dict() for j in jobs], root=str(root), storage=storage, study_name=study_name,
                  stale_after_s=stale_after_s, poll_s=poll_s)
    with _progress_bar(not_done, "runs", progress) as bar:
        if workers == 1:
            out = storage_worker(**kwargs, progress=progress)
            outs = [out]
        else:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
                futures = [pool.submit(_storage_worker_entry, dict(kwargs)) for _ in range(workers)]
                try:
                    last = not_done
                    remaining = set(futures)
                    while remaining:
                        _, remaining = wait(remaining, timeout=max(1.0, poll_s), return_when=FIRST_COMPLETED)
                        now, _r = queue.pending(jobs, root)
                        bar.update(max(0, last - now))
                        last = now
                except KeyboardInterrupt:
                    _interrupt_pool(pool)
                    raise
                outs = [f.result() for f in futures]
        bar.update(bar.total - bar.n)
    report.ran = sum(o["ran"] for o in outs)
    report.failures = [tuple(f) for o in outs for f in o["failures"]]
    report.remote_results = queue.completed_results()
    return report


# ============================================================================================== results
def collect_results(jobs: Iterable[Job], root: str | os.PathLike[str],
                    remote: Mapping[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """key -> result of every finished job: from its directory / file, else from the storage (``remote``)."""
    root = Path(root)
    out: dict[str, dict[str, Any]] = {}
    for job in jobs:
        path = root / job.key
        if is_done(path):
            out[job.key] = load_result(path)
        elif remote and job.key in remote:
            out[job.key] = dict(remote[job.key])
    return out
