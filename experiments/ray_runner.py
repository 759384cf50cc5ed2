"""Sweeps on a Ray cluster (``compare`` / ``reproduce --ray-address HOST:PORT``): every unfinished run is one Ray task.

- The driver (the command, on any machine that reaches the cluster) submits one task per unfinished job, with
  ``num_cpus=1`` (each task trains with one torch thread), longest first; Ray places them on the nodes' CPUs.
- A task runs its job into a scratch directory on its own node (``<node temp dir>/sb3-hcmix-ray/<driver id>``, so
  no shared filesystem is needed), returns the finished run directory (model, metrics, ``done.json``) or reference
  file to the driver and removes its scratch copy. The driver publishes it under ``--out`` the way a local run is
  published (temp directory, one rename): the output directory, resumption and the tables are those of a local run.
- A worker process or a node that dies: Ray runs the task again (:data:`RAY_TASK_RETRIES`). An exception raised by
  the run itself is not retried (it would fail again) and is reported as a failed run, as locally.
- Ctrl-C / SIGTERM on the driver cancels the tasks (a KeyboardInterrupt inside each of them, so their temp
  directories are removed) and the command exits with 130 / 143; runs that reached the driver are kept.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from experiments.jobs import execute_job
from experiments.rundir import check_replaceable_run, cleanup_stale_tmp, publish_run, tmp_name, write_json_atomic
from experiments.specs import Job, TrainSpec, job_from_dict
from sb3_hcmix.serialization import host_name
from tuning.cluster import cancel_tasks, connected, task_error
from tuning.interrupts import as_received

#: Ray re-runs a task whose worker process or node died up to this many times (Ray's own default for tasks).
RAY_TASK_RETRIES = 3
#: Prefix of every task name: a running task's process is titled ``ray::sb3-hcmix <job key>`` (``ps``).
TASK_NAME_PREFIX = "sb3-hcmix"


# ============================================================================================== the task
def scratch_base() -> Path:
    """The scratch directory of sweeps on this node: ``<temp dir>/sb3-hcmix-ray`` (one subdirectory per driver)."""
    return Path(tempfile.gettempdir()) / "sb3-hcmix-ray"


def scratch_root(driver_id: str) -> Path:
    """Where the tasks of one driver build their runs on a node."""
    return scratch_base() / driver_id


def _tidy_scratch(base: Path) -> None:
    """Remove what killed or cancelled tasks left on this node: temp directories of dead processes of this host
    (:func:`~experiments.rundir.cleanup_stale_tmp`) and empty directories. A live task's directories hold files (or
    are recreated by its next write), so they are not touched."""
    if not base.is_dir():
        return
    dirs = sorted((d for d in base.rglob("*") if d.is_dir() and not d.is_symlink()), key=lambda d: len(d.parts),
                  reverse=True)
    for d in dirs:
        cleanup_stale_tmp(d)
    for d in dirs:
        with contextlib.suppress(OSError):
            d.rmdir()  # only if empty


def _pack(path: Path) -> dict[str, Any]:
    """A finished run directory (``files``: relative path -> bytes) or reference file (``data``) as a result."""
    if path.is_file():
        return {"data": path.read_bytes()}
    files = {}
    for entry in sorted(path.rglob("*")):
        if entry.is_file() and not entry.is_symlink():
            files[entry.relative_to(path).as_posix()] = entry.read_bytes()
    return {"files": files}


def _remove_scratch(path: Path, root: Path) -> None:
    """Remove the scratch copy of one job (ours: built under this driver's scratch root) and emptied parents."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    parent = path.parent
    while parent == root or root in parent.parents:  # up to and including this driver's scratch root
        try:
            parent.rmdir()  # only if empty: another task of this driver may be building a sibling
        except OSError:
            break
        parent = parent.parent


def run_job_task(job_dict: dict[str, Any], driver_id: str) -> dict[str, Any]:
    """The body of one Ray task: run the job in the node's scratch directory, return its files."""
    from sb3_hcmix.utils import set_torch_threads

    set_torch_threads(None)  # one torch thread, as in a local pool worker (Ray gives the task one CPU)
    job = job_from_dict(job_dict)
    _tidy_scratch(scratch_base())
    root = scratch_root(driver_id)
    path = root / job.key
    try:
        execute_job(job, root, progress=False)  # a copy finished by an earlier attempt is reused
        return {"key": job.key, "host": host_name(), "pid": os.getpid(), **_pack(path)}
    finally:  # also after a failure or a cancel (the run removed its own temp directory)
        _remove_scratch(path, root)


# ============================================================================================== the driver
def _safe_relative(name: str) -> PurePosixPath:
    rel = PurePosixPath(name)
    if not name or rel.is_absolute() or any(part in ("", ".", "..") for part in rel.parts):
        raise ValueError(f"refusing a result file outside its run directory: {name!r}")
    return rel


def publish_result(root: Path, job: Job, result: dict[str, Any]) -> None:
    """Write a task's result under ``root`` as a local run would have (atomically; a finished run is kept)."""
    final = root / job.key
    if "data" in result:  # a reference file: JSON written by write_json_atomic on the node
        write_json_atomic(final, json.loads(result["data"]))
        return
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for name, data in result["files"].items():
            target = tmp.joinpath(*_safe_relative(name).parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        publish_run(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _submit(ray: Any, jobs: Sequence[Job], root: Path, on_done: Callable[[Job, str | None], None]) -> dict[Any, Job]:
    """One task per job (a job whose directory is not ours fails here, before any work)."""
    remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES, retry_exceptions=False)(run_job_task)
    driver_id = f"{host_name()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    refs: dict[Any, Job] = {}
    for job in jobs:
        if isinstance(job, TrainSpec):
            try:
                check_replaceable_run(root / job.key)
            except FileExistsError as exc:
                on_done(job, f"FileExistsError: {exc}")
                continue
        ref = remote.options(name=f"{TASK_NAME_PREFIX} {job.key}").remote(job.to_dict(), driver_id)
        refs[ref] = job
    return refs


def run_on_ray(jobs: Sequence[Job], root: Path, address: str, on_done: Callable[[Job, str | None], None],
               log: Callable[[str], None]) -> None:
    """Run ``jobs`` as Ray tasks on the cluster at ``address``; ``on_done(job, error or None)`` as each ends.

    Raises:
        tuning.cluster.ClusterError: the cluster cannot be used (before any job ran).
    """
    with connected(address) as ray:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        log(f"Ray cluster at {address}: {len(ray.nodes())} node(s), {cpus} CPU(s); {len(jobs)} run(s) to do")
        refs = _submit(ray, jobs, root, on_done)
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)  # a timeout: Ctrl-C is seen at once
                for ref in ready:
                    job = refs.pop(ref)
                    try:
                        publish_result(root, job, ray.get(ref))
                    except (ray.exceptions.RayError, OSError, ValueError) as exc:
                        on_done(job, task_error(ray, exc))
                        continue
                    on_done(job, None)
        except KeyboardInterrupt as exc:
            cancel_tasks(ray, refs)
            raise as_received(exc) from None
