"""Optuna for any SB3 or sb3_hcmix model: search spaces, the trial core (train, evaluate, prune, record), and studies
shared across worker processes, machines and Ray clusters whose best trial becomes a preset.

Nothing here knows the AeBS problem. A model and env of your own (docs/TUNING.md has the 10-line example)::

    from tuning.generic import optimize
    study = optimize(make_model, evaluate, SEARCH_SPACES["vdn"], timesteps=20_000, n_trials=16)

Studies with many workers take a :class:`tuning.study.StudySettings` (what is trained, how it is scored, the
budget): ``tuning.workers.run_study(settings, n_trials=16, workers=2, storage="postgresql://...")``. The AeBS
application's studies (``experiments.study.tune``, ``sb3-hcmix tune``) are such settings.

This package's ``__init__`` imports nothing, so that the command line can print an install hint when Optuna is
missing. See ``docs/TUNING.md``.
"""
