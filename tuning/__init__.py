"""Hyperparameter tuning of every algorithm with Optuna: search spaces, studies shared across workers and
machines, and tuned presets (``tuning/presets/<algo>.json``, ``--hyperparams tuned``).

Python API::

    from tuning import run_study, export_best
    study = run_study("hcmix", n_trials=16, workers=2)           # or storage="postgresql://..."
    export_best(study, "tuning/presets/hcmix.json")

Command line: ``sb3-hcmix tune ...`` or ``python -m tuning ...`` (:mod:`tuning.cli`). See ``docs/TUNING.md``.
"""

from tuning.presets import available_tuned_presets, load_hyperparams_file, load_tuned_preset

__all__ = [
    "SEARCH_SPACES",
    "TrialDiverged",
    "TuneSettings",
    "available_tuned_presets",
    "best_constructor_kwargs",
    "best_preset",
    "export_best",
    "fail_stale_trials",
    "get_space",
    "load_hyperparams_file",
    "load_tuned_preset",
    "open_study",
    "resolve_storage",
    "run_study",
    "study_summary",
    "write_report",
]


def __getattr__(name: str):
    # lazy: `tuning.presets` is imported by sb3_hcmix.algorithms and must not pull in optuna and the trainers
    if name in ("SEARCH_SPACES", "get_space"):
        from tuning import spaces

        return getattr(spaces, name)
    if name in ("TrialDiverged", "TuneSettings"):
        from tuning import objective

        return getattr(objective, name)
    if name in ("best_constructor_kwargs", "best_preset", "export_best"):
        from tuning import export

        return getattr(export, name)
    if name in ("fail_stale_trials", "open_study", "run_study", "study_summary"):
        from tuning import study

        return getattr(study, name)
    if name == "write_report":
        from tuning.report import write_report

        return write_report
    if name == "resolve_storage":
        from tuning.storage import resolve_storage

        return resolve_storage
    raise AttributeError(f"module 'tuning' has no attribute {name!r}")
