"""Experiments: atomic resumable runs, budgets and sweeps, tables and plots behind the ``sb3-hcmix`` command line.

- :mod:`~experiments.runs`: one (algorithm, setting, seed) run = one directory written atomically
  (model, metrics, config, ``done.json`` last); the reference layouts of a setting = one JSON file.
- :mod:`~experiments.budgets`: the ``quick`` / ``paper`` run budgets; :mod:`~experiments.sweeps`: the paper's
  figure sweeps and the job lists of a command.
- :mod:`~experiments.execution`: runs the jobs (resume first) in this process, on a local process pool, or as Ray
  tasks on a cluster of machines (:mod:`~experiments.ray_runner`, docs/CLUSTER.md).
- :mod:`~experiments.tables`: per-algorithm means with 95 % confidence intervals, CSV / JSON / console.
- :mod:`~experiments.plots`: learning curves, bar charts, deployment maps, the paper's figure layouts.
- :mod:`~experiments.compare` and :mod:`~experiments.reproduce`: the two top-level commands.
"""

from experiments.runs import (
    EvalSettings,
    ReferenceSettings,
    ReferenceSpec,
    TrainSpec,
    execute_job,
    is_done,
    load_result,
)

__all__ = [
    "EvalSettings",
    "ReferenceSettings",
    "ReferenceSpec",
    "TrainSpec",
    "execute_job",
    "is_done",
    "load_result",
]
