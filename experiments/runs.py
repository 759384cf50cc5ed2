"""One experiment run = one directory (or, for the references of a setting, one file), written atomically, so that
a sweep can always be resumed: the entry point of the run layer.

- :mod:`experiments.specs`: what defines a job (:class:`TrainSpec`, :class:`ReferenceSpec`, their settings); keys
  are content hashes, so a changed option gives a new run and a shared setting is run once.
- :mod:`experiments.rundir`: the on-disk contract (atomic JSON, temp names, ownership markers, ``done.json``, publish).
- :mod:`experiments.training`: a train run (model, learning curve, final evaluation, metrics).
- :mod:`experiments.reference_jobs`: a reference job (random, k-means and optimized layouts of a setting).
- :mod:`experiments.payloads`: the JSON forms of evaluation results (metrics.json, reference files).

This module re-exports the names the commands use from all of them but :mod:`experiments.training`, and
:func:`execute_job` runs either kind of job. :mod:`experiments.training` is imported only when a train run starts:
it imports Stable-Baselines3, which would otherwise slow the start of every command (``--help`` included).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.payloads import evaluation_payload, references_payload
from experiments.reference_jobs import execute_reference, optimizer_safety_net_note
from experiments.rundir import (
    CHECKPOINT_DIR,
    DONE_FILE,
    OUTPUT_MARKER,
    RUN_MARKER,
    check_replaceable_run,
    claim_output_dir,
    cleanup_stale_tmp,
    host_name,
    is_done,
    load_result,
    publish_run,
    read_json,
    tmp_name,
    write_json_atomic,
)
from experiments.specs import (
    DEFAULT_EVAL_SEED,
    FORMAT_VERSION,
    EvalSettings,
    Job,
    ReferenceSettings,
    ReferenceSpec,
    TrainSpec,
    describe_config,
    job_cost,
    job_from_dict,
    setting_slug,
)

__all__ = [
    "CHECKPOINT_DIR", "DEFAULT_EVAL_SEED", "DONE_FILE", "FORMAT_VERSION", "OUTPUT_MARKER", "RUN_MARKER", "EvalSettings",
    "Job", "ReferenceSettings", "ReferenceSpec", "TrainSpec", "check_replaceable_run", "claim_output_dir",
    "cleanup_stale_tmp", "describe_config", "evaluation_payload", "execute_job", "execute_reference", "host_name", "is_done", "job_cost",
    "job_from_dict", "load_result", "optimizer_safety_net_note", "publish_run", "read_json", "references_payload",
    "setting_slug", "tmp_name", "write_json_atomic",
]


def execute_job(job: Job, root: str | os.PathLike[str], *, progress: bool | None = False,
                on_progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run one job (train run or reference file) under ``root``; finished jobs are skipped."""
    path = Path(root) / job.key
    if isinstance(job, TrainSpec):
        from experiments.training import execute_train

        return execute_train(job, path, progress=progress, on_progress=on_progress)
    return execute_reference(job, path, progress=progress)
