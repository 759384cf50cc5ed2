"""Tuning workers as Ray tasks (``tune --ray-address HOST:PORT``): ``workers`` tasks, each one worker of the study
(:func:`tuning.workers.run_worker`, one CPU, one torch thread) on whichever nodes Ray picks.

The workers share the study through its storage, so it must be a database every node reaches (PostgreSQL, MySQL);
a journal or SQLite file lives on one machine. A task whose worker process or node dies is run again by Ray
(:data:`RAY_TASK_RETRIES`); the trial it was running is failed by Optuna's heartbeat after the grace period and
queued again (:func:`tuning.storage.retry_stale_trial`). Ctrl-C / SIGTERM on the command cancels the tasks.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from tuning.cluster import cancel_tasks, connected, task_error
from tuning.interrupts import as_received

#: Ray re-runs a worker task whose process or node died up to this many times.
RAY_TASK_RETRIES = 3


def check_cluster_storage(storage: Any) -> None:
    """A storage every node of a cluster reaches: a PostgreSQL / MySQL URL.

    Raises:
        ValueError: naming the storage and what is allowed.
    """
    text = "" if storage is None else os.fspath(storage)
    scheme = text.split("://", 1)[0].split("+", 1)[0].lower() if "://" in text else ""
    if scheme not in ("postgresql", "postgres", "mysql", "mariadb"):
        from tuning.storage import redact

        shown = "the default journal file" if storage is None else repr(redact(text))
        raise ValueError(f"--ray-address needs --storage to be a database every node reaches (postgresql://... or "
                         f"mysql://...), got {shown}: a journal or SQLite file lives on one machine")


def run_workers_on_ray(entry: Callable[[dict[str, Any]], Any], worker_kwargs: Sequence[dict[str, Any]], address: str,
                       refresh: Callable[[], None]) -> None:
    """Run ``entry(kwargs)`` as one Ray task per item of ``worker_kwargs``; ``refresh()`` every 2 s meanwhile.

    Raises:
        tuning.cluster.ClusterError: the cluster cannot be used. RuntimeError: some workers failed.
    """
    with connected(address) as ray:
        remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES, retry_exceptions=False)(entry)
        refs = [remote.options(name=f"sb3-hcmix tune worker {i}").remote(kw) for i, kw in enumerate(worker_kwargs)]
        errors = []
        try:
            remaining = list(refs)
            while remaining:
                ready, remaining = ray.wait(remaining, num_returns=1, timeout=2.0)
                for ref in ready:
                    try:
                        ray.get(ref)
                    except ray.exceptions.RayError as exc:  # the worker's own exception, or its death
                        errors.append(task_error(ray, exc))
                refresh()
        except KeyboardInterrupt as exc:
            cancel_tasks(ray, refs)
            raise as_received(exc) from None
    if errors:
        raise RuntimeError(f"{len(errors)} of {len(worker_kwargs)} tuning workers failed on the cluster: {errors[0]}")
