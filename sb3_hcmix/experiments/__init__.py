"""Experiments: atomic resumable runs, presets and sweeps, tables and plots behind the ``sb3-hcmix`` command line.

- :mod:`~sb3_hcmix.experiments.runs`: one (algorithm, setting, seed) run = one directory written atomically
  (model, metrics, config, ``done.json`` last); the reference layouts of a setting = one JSON file.
- :mod:`~sb3_hcmix.experiments.sweeps`: the ``quick`` / ``paper`` presets, the paper's figure sweeps, and the work
  queue (a local process pool, or an Optuna storage shared by workers on several machines).
- :mod:`~sb3_hcmix.experiments.tables`: per-algorithm means with 95 % confidence intervals, CSV / JSON / console.
- :mod:`~sb3_hcmix.experiments.plots`: learning curves, bar charts, deployment maps, the paper's figure layouts.
- :mod:`~sb3_hcmix.experiments.compare` and :mod:`~sb3_hcmix.experiments.reproduce`: the two top-level commands.
"""

from sb3_hcmix.experiments.runs import (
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
