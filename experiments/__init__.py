"""Experiments: atomic resumable runs, budgets and sweeps, tables and plots behind the ``sb3-hcmix`` command line.

- :mod:`~experiments.specs`: what defines a job (a train run or the references of a setting; keys are content
  hashes); :mod:`~experiments.rundir`: one (algorithm, setting, seed) run = one directory written atomically
  (model, metrics, config, ``done.json`` last), the reference layouts of a setting = one JSON file;
  :mod:`~experiments.training` and :mod:`~experiments.reference_jobs`: the two kinds of job.
- :mod:`~experiments.budgets`: the ``quick`` / ``paper`` run budgets; :mod:`~experiments.sweeps`: the paper's
  figure sweeps and the job lists of a command.
- :mod:`~experiments.execution`: runs the jobs (resume first) in this process, on a local process pool, or as Ray
  tasks on a cluster of machines (:mod:`~experiments.ray_runner`, docs/CLUSTER.md).
- :mod:`~experiments.tables`: per-algorithm means with 95 % confidence intervals, CSV / JSON / console.
- :mod:`~experiments.plots`: learning curves, bar charts, deployment maps, the paper's figure layouts.
- :mod:`~experiments.compare` and :mod:`~experiments.reproduce`: the two top-level commands.
"""

from experiments.jobs import execute_job
from experiments.rundir import is_done, load_result
from experiments.specs import EvalSettings, ReferenceSettings, ReferenceSpec, TrainSpec

__all__ = [
    "EvalSettings",
    "ReferenceSettings",
    "ReferenceSpec",
    "TrainSpec",
    "execute_job",
    "is_done",
    "load_result",
]
