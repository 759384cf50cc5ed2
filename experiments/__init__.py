"""Experiments: atomic resumable runs, presets and sweeps, tables and plots behind the ``sb3-hcmix`` command line.

- :mod:`~experiments.runs`: one (algorithm, setting, seed) run = one directory written atomically
  (model, metrics, config, ``done.json`` last); the reference layouts of a setting = one JSON file.
- :mod:`~experiments.sweeps`: the ``quick`` / ``paper`` presets, the paper's figure sweeps, and the work
  queue (a local process pool, or an Optuna storage shared by workers on several machines).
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
