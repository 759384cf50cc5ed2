"""Run one job of a sweep, whatever its kind: a train run (:mod:`experiments.training`) or the reference layouts of a
setting (:mod:`experiments.reference_jobs`). The runners (this process, :mod:`experiments.local_pool`,
:mod:`experiments.ray_runner`) all call :func:`execute_job`."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.reference_jobs import execute_reference
from experiments.specs import Job, TrainSpec


def execute_job(job: Job, root: str | os.PathLike[str], *, progress: bool | None = False,
                on_progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run one job (train run or reference file) under ``root``; finished jobs are skipped.

    :mod:`experiments.training` is imported only when a train run starts: it imports Stable-Baselines3, which would
    otherwise slow the start of every command (``--help`` included)."""
    path = Path(root) / job.key
    if isinstance(job, TrainSpec):
        from experiments.training import execute_train

        return execute_train(job, path, progress=progress, on_progress=on_progress)
    return execute_reference(job, path, progress=progress)
