"""The local worker pool of a sweep (``--workers W``): a spawn-context ``ProcessPoolExecutor`` of W processes.

Each worker trains with one torch thread (two threads made each op ~10x slower on 2 cores), ends with its parent
(even after ``kill -9``), and handles interrupts itself (:func:`_worker_signal`): Ctrl-C or SIGTERM interrupts the
running job once, whose cleanup removes its temp directory; an idle worker exits quietly.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from experiments.jobs import execute_job
from experiments.specs import Job, job_from_dict

#: Set in a pool worker once it was interrupted: it then refuses the jobs still queued for it, instead of
#: starting a new run for each of them (the pool's worker loop catches the KeyboardInterrupt and goes on).
_INTERRUPTED = False
#: Whether a pool worker is inside a job (an interrupt then cleans the job up; an idle worker just exits).
_IN_JOB = False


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
    """Process-pool initializer: one torch thread, interrupts handled by :func:`_worker_signal`, and the worker ends
    with its parent."""
    from sb3_hcmix.utils import set_torch_threads
    from tuning.processes import exit_with_parent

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


def run_pool(jobs: Sequence[Job], root: str, workers: int, on_done: Callable[[Job, str | None], None]) -> None:
    """Run ``jobs`` on ``workers`` local processes; ``on_done(job, error or None)`` as each one ends."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
        futures = {pool.submit(_run_job_dict, j.to_dict(), str(root)): j for j in jobs}
        try:
            remaining = set(futures)
            while remaining:
                done, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        fut.result()
                    except Exception as exc:  # one failed run must not lose the others
                        on_done(futures[fut], f"{type(exc).__name__}: {exc}")
                        continue
                    on_done(futures[fut], None)
        except KeyboardInterrupt:
            _interrupt_pool(pool)
            raise


def _interrupt_pool(pool: ProcessPoolExecutor) -> None:
    """Ctrl-C: cancel queued jobs and pass SIGINT on to the workers.

    On a terminal the workers got the SIGINT already (same process group); when only this process was signalled
    they would otherwise finish their current run before the pool's exit returns. Interrupted workers remove their
    temp directories on the way out, and finished runs are untouched either way.
    """
    # read before shutdown(), which sets the (private, but stable since Python 3.8) _processes to None
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGINT)
