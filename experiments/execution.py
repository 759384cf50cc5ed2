"""Run the jobs of a sweep and collect their results.

:func:`execute_jobs` skips every job whose run directory (or reference file) is finished -- that is what makes every
command resumable -- and runs the others in this process (``workers=1``), on a local process pool
(:mod:`experiments.local_pool`, ``workers=W``) or as Ray tasks on a cluster (:mod:`experiments.ray_runner`,
``ray_address``). Either way the finished runs end up under the same output directory, and
:func:`collect_results` reads them from there.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.jobs import execute_job
from experiments.rundir import is_done, load_result
from experiments.specs import Job, TrainSpec, job_cost


@dataclass
class RunReport:
    """What :func:`execute_jobs` did."""

    total: int = 0
    skipped: int = 0  #: already finished before the command started
    ran: int = 0  #: executed by this command
    failures: list[tuple[str, str]] = field(default_factory=list)  #: (key, error)
    wall_s: float = 0.0


def progress_bar(total: int, desc: str, enabled: bool | None):
    """A tqdm bar over runs; ``enabled=None`` shows it only on a terminal (tqdm's ``disable=None``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=None if enabled is None else not enabled,
                dynamic_ncols=True)


def job_label(job: Job) -> str:
    if isinstance(job, TrainSpec):
        return f"{job.algo} seed {job.seed}"
    return "references"


def execute_jobs(
    jobs: Sequence[Job],
    root: str | os.PathLike[str],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] = print,
) -> RunReport:
    """Run every unfinished job of ``jobs`` under ``root``; finished ones are skipped (resume).

    Args:
        jobs: train runs and reference files.
        root: output directory (``<root>/<job.key>``).
        workers: parallel worker processes on this machine (each with one torch thread); ignored with
            ``ray_address`` (the cluster's CPUs decide).
        ray_address: ``HOST:PORT`` of a Ray cluster to run the jobs on (``None``: this machine).
        progress: show progress bars.
        log: where status lines go.

    Returns:
        :class:`RunReport`; failed jobs are listed there (the others still ran).

    Raises:
        tuning.cluster.ClusterError: the Ray cluster cannot be used (nothing has run).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    report = RunReport(total=len(jobs))
    pending = [j for j in jobs if not is_done(root / j.key)]
    report.skipped = len(jobs) - len(pending)
    if report.skipped:
        log(f"{report.skipped} of {len(jobs)} jobs already finished (skipped)")
    if pending:
        if workers > 1 or ray_address is not None:
            # longest first: the last job to start is then a short one, so workers finish together
            pending.sort(key=job_cost, reverse=True)
        with progress_bar(len(pending), "runs", progress) as bar:
            def on_done(job: Job, error: str | None) -> None:
                if error is None:
                    report.ran += 1
                else:
                    report.failures.append((job.key, error))
                    log(f"FAILED {job.key}: {error}")
                bar.set_postfix_str(job_label(job))
                bar.update(1)

            if ray_address is not None:
                from experiments.ray_runner import run_on_ray

                run_on_ray(pending, root, ray_address, on_done, log)
            elif workers > 1:
                from experiments.local_pool import run_pool

                run_pool(pending, str(root), workers, on_done)
            else:
                _run_here(pending, root, progress, on_done)
    report.wall_s = time.perf_counter() - t0
    return report


def _run_here(jobs: Sequence[Job], root: Path, progress: bool | None,
              on_done: Callable[[Job, str | None], None]) -> None:
    for job in jobs:
        try:
            execute_job(job, root, progress=progress)
        except Exception as exc:  # keep going: one failed run must not lose the others
            on_done(job, f"{type(exc).__name__}: {exc}")
            continue
        on_done(job, None)


def collect_results(jobs: Iterable[Job], root: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """key -> result of every finished job (from its run directory or reference file)."""
    root = Path(root)
    return {job.key: load_result(root / job.key) for job in jobs if is_done(root / job.key)}
