"""Tuned hyperparameter presets shipped with the package (``tuning/presets/<algo>.json``) and preset files.

A preset file is what ``sb3-hcmix tune --export-best`` writes (:func:`tuning.export.export_best`)::

    {"algo": "hcmix", "config": {...AeBSConfig fields...}, "hyperparams": {...build_model set...},
     "value": 1.23, "study": "hcmix-default", "n_trials": 16, "date": "2026-...", ...}

``hyperparams`` is the format of :func:`sb3_hcmix.algorithms.build_model` (SB3 keyword arguments plus ``net_arch``,
``noise_std`` and ``policy_kwargs``). A bare hyperparameter dict (a JSON object without the ``hyperparams`` key) is
accepted as a file too.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

PRESET_DIR = Path(__file__).resolve().parent


def available_tuned_presets() -> list[str]:
    """Algorithms with a shipped tuned preset."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


#: Suffixes read as YAML (rl-baselines3-zoo's hyperparameter files); anything else is JSON.
YAML_SUFFIXES = (".yml", ".yaml")


def _read_yaml(path: Path) -> Any:
    """A YAML file's content (``yaml.safe_load``: plain data only, no Python objects or ``dict(...)`` strings)."""
    try:
        import yaml
    except ImportError:  # PyYAML comes with Optuna; a minimal install may still lack it
        raise ValueError(f"hyperparameter file {str(path)!r} is YAML, which needs PyYAML: pip install pyyaml "
                         "(or give the same content as a .json file)") from None
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        first = (str(exc).strip().splitlines() or [""])[0]
        raise ValueError(f"hyperparameter file {str(path)!r} is not valid YAML: {first}") from None


def read_preset_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The whole preset document of ``path`` (a bare hyperparameter dict is wrapped as ``{"hyperparams": ...}``).

    ``.json`` files are JSON, ``.yml`` / ``.yaml`` files YAML (the same structure, as rl-baselines3-zoo writes them).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if it is not a JSON object, or ``hyperparams`` is not an object.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {str(path)!r} does not exist")
    if path.suffix.lower() in YAML_SUFFIXES:
        data = _read_yaml(path)
    else:
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"hyperparameter file {str(path)!r} is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"hyperparameter file {str(path)!r} must hold a JSON object, got {type(data).__name__}")
    if "hyperparams" not in data:
        data = {"hyperparams": data}
    if not isinstance(data["hyperparams"], dict):
        raise ValueError(f"'hyperparams' of {str(path)!r} must be a JSON object, got {type(data['hyperparams']).__name__}")
    return data


def load_hyperparams_file(path: str | os.PathLike[str], algo: str | None = None) -> dict[str, Any]:
    """The hyperparameter set of a preset file (export of ``tune --export-best``, or a bare dict).

    Args:
        path: the JSON file.
        algo: if given and the file names an algorithm, they must agree.

    Raises:
        FileNotFoundError, ValueError: missing file, bad JSON, or a preset of another algorithm.
    """
    data = read_preset_file(path)
    if algo is not None and data.get("algo") not in (None, algo):
        raise ValueError(f"hyperparameter file {str(path)!r} is a preset for {data['algo']!r}, not for {algo!r}")
    return dict(data["hyperparams"])


def tuned_preset_path(algo: str) -> Path:
    return PRESET_DIR / f"{algo}.json"


def load_tuned_preset(algo: str) -> dict[str, Any]:
    """The shipped tuned hyperparameters of ``algo`` (``tuning/presets/<algo>.json``).

    Raises:
        ValueError: if no tuned preset is shipped for ``algo`` (the message lists those that are).
    """
    path = tuned_preset_path(algo)
    if not path.is_file():
        raise ValueError(
            f"no tuned preset for {algo!r}; tuned presets exist for {available_tuned_presets()} "
            f"(make one: sb3-hcmix tune --algo {algo} --trials N, then --export-best --out {path})"
        )
    return load_hyperparams_file(path, algo=algo)


__all__ = [
    "PRESET_DIR",
    "available_tuned_presets",
    "load_hyperparams_file",
    "load_tuned_preset",
    "read_preset_file",
    "tuned_preset_path",
]
