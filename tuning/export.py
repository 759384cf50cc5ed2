"""Write the best trial of a study as a preset file: the constructor keywords of the best trial, with the settings
the study was created with (the AeBS application's ``train``, ``compare`` and ``reproduce`` accept it)."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

from sb3_hcmix.presets import normalize_preset
from sb3_hcmix.serialization import atomic_path
from tuning.study import finished_trials, stored_settings


def best_preset(study: optuna.Study) -> dict[str, Any]:
    """The preset document of the study's best COMPLETE trial.

    Raises:
        ValueError: if the study has no completed trial.
    """
    complete = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.value is not None]
    if not complete:
        raise ValueError(f"study {study.study_name!r} has no completed trial to export yet")
    best = max(complete, key=lambda t: t.value)
    settings = stored_settings(study)
    hyperparams = best.user_attrs.get("hyperparams")
    if not isinstance(hyperparams, dict):
        raise ValueError(f"trial {best.number} of study {study.study_name!r} has no recorded hyperparams")
    return {
        "algo": settings.get("algo"),
        "config": settings.get("config"),
        # constructor keywords (a study of an earlier version recorded net_arch / noise_std: normalized here)
        "hyperparams": normalize_preset(hyperparams),
        "value": best.value,
        "value_name": study.user_attrs.get("objective"),
        "seed_values": best.user_attrs.get("seed_values"),
        "study": study.study_name,
        "trial": best.number,
        "params": best.params,
        "n_trials": len(finished_trials(study)),
        "budget": {k: v for k, v in settings.items() if k not in ("algo", "config")},
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def best_constructor_kwargs(study: optuna.Study) -> dict[str, Any]:
    """The best COMPLETE trial's whole preset: ``study.best_params`` plus what a parameter cannot hold (e.g.
    ``policy_kwargs``, which Optuna's scalar parameters cannot be), so that
    ``VDNDDPG("MlpPolicy", env, **best_constructor_kwargs(study))`` is the tuned model also for a study that pinned
    ``policy_kwargs`` or was created by an earlier version (whose parameters, like ``net_width``, were not constructor
    keywords). For DDPG / TD3, ``action_noise_sigma`` stands for ``NormalActionNoise`` (docs/TUNING.md)."""
    return best_preset(study)["hyperparams"]


def export_best(study: optuna.Study, out: str | os.PathLike[str]) -> Path:
    """Write :func:`best_preset` of ``study`` to ``out`` (JSON); return the path."""
    doc = best_preset(study)
    path = Path(out)
    _check_replaceable_preset(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def _check_replaceable_preset(path: Path) -> None:
    """Refuse (``FileExistsError``) to overwrite anything but a preset this module wrote (a user's file is kept)."""
    if not os.path.lexists(path):
        return
    doc = None
    if path.is_file():
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            doc = None
    if not (isinstance(doc, dict) and {"algo", "hyperparams", "study", "trial"} <= set(doc)):
        raise FileExistsError(f"--out {str(path)!r} exists and is not a preset written by --export-best; it is left "
                              "untouched: choose another --out")
