"""Hyperparameter tuning of every algorithm with Optuna: search spaces, and studies shared across workers and
machines whose best trial becomes a preset (``sb3-hcmix tune --export-best``; the shipped tuned presets are data
files of the plugin, ``sb3_hcmix/presets/tuned/<algo>.json``, read with ``--hyperparams tuned``).

Python API (each module imports Optuna; this package's ``__init__`` imports nothing, so that ``tuning.cli`` can
print an install hint when Optuna is missing)::

    from tuning.workers import run_study
    from tuning.export import export_best
    study = run_study("hcmix", n_trials=16, workers=2)           # or storage="postgresql://..."
    VDNDDPG("MlpPolicy", env, **study.best_params)             # a trial's parameters are constructor keywords
    export_best(study, "sb3_hcmix/presets/tuned/hcmix.json")

Command line: ``sb3-hcmix tune ...`` or ``python -m tuning ...`` (:mod:`tuning.cli`). See ``docs/TUNING.md``.
"""
