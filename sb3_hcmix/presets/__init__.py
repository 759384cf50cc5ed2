"""Presets: named sets of constructor keyword arguments, built in or tuned, and the one reader of preset files.

A *preset* is one thing everywhere in this project: the keyword arguments of the algorithm's class, as JSON data
(``HCMIXDDPG("MlpPolicy", env, **get_preset("paper"))``). The one key that is not the class's own is
``action_noise_sigma`` for stock SB3 DDPG / TD3, whose constructors take an ``ActionNoise`` object, which JSON cannot
hold: :func:`experiments.algorithms.build_model` turns it into ``NormalActionNoise`` (HCMIX/QMIX/VDN-DDPG and
``make_iddpg`` take ``action_noise_sigma`` themselves).

Built in (:data:`PRESETS`, for :class:`sb3_hcmix.HCMIXDDPG` and QMIX/VDN-DDPG):

- ``"paper"``: Table 2 of He et al. (2023): per-agent networks [64, 64] ReLU, Adam 0.01 for actor and critic,
  soft-update rate 0.5, epsilon-greedy 0.1, replay memory 10,000, batch 256. The paper gives no discount, noise or
  warm-up; those are this package's defaults.
- ``"default"``: exactly the constructor defaults of :class:`sb3_hcmix.HCMIXDDPG` (a test keeps them equal): Adam
  1e-3, FACMAC's target rate tau 0.001 and gradient-norm clipping 0.5, gamma 0.99, buffer 100k, batch 256, Gaussian
  noise 0.1, 1,000 warm-up steps, a gradient step per env step. :func:`experiments.algorithms.resolve_preset` derives
  every other algorithm's built-in presets from these (docs/ALGORITHMS.md says why these values).

- ``"mpe"``: for PettingZoo tasks of your own (measured over 5 seeds for HCMIX/QMIX/VDN-DDPG on mpe2's
  ``simple_spread_v4`` and ``simple_reference_v3``): the defaults with one gradient step every 4 env steps
  (``train_freq=4``), TD3's clipped double Q, target smoothing and delayed policy updates (``n_critics=2``,
  ``target_policy_noise=0.2``, ``policy_delay=2``), a shorter horizon and a faster target (``gamma=0.95``,
  ``tau=0.005``) and the bootstrap bounded to the value range of the rewards (``clip_td_target=True``). With the
  defaults VDN-DDPG lost what it learned on simple_spread by 120,000 steps (one seed, the issue's run;
  docs/ALGORITHMS.md, "Learners that do not collapse", hypotheses 1-6). It is not the AeBS preset: on AeBS
  layouts that change every episode it loses one seed of five of HCMIX-DDPG and of QMIX-DDPG, where the
  constructor defaults on 16 copies with ``gradient_steps=4`` learn on every seed. On a VecEnv of n copies
  ``train_freq`` counts steps of all copies at once (SB3's convention): ``train_freq=1, gradient_steps=n // 4``
  keeps the same ratio (``get_preset("mpe", n_envs=n)`` gives it).
- ``"resampled"``: for AeBS layouts that change every episode (``AeBSConfig(resample_ues=True)``), measured on one
  copy and on 16 (docs/ALGORITHMS.md, "Learners that do not collapse"); ``get_preset("resampled", n_envs=n)`` gives
  the one for ``n`` copies. On one copy: the defaults with one gradient step every 4 env steps, TD3's clipped double
  Q, target smoothing and delayed policy updates, and layer normalisation in the per-agent critics
  (``critic_layer_norm=True``); unlike ``"mpe"`` it keeps the defaults' slow target and long horizon
  (``tau=0.001``, ``gamma=0.99``), which lose seeds on changing layouts. With the defaults on one copy one
  HCMIX-DDPG seed in four collapsed with its AeBSs at the edge. On n > 1 copies: the constructor defaults at the
  same gradient steps per env step (one every 4; ``train_freq=1, gradient_steps=4`` on 16 copies), which beat the
  one-copy settings there (2 to 8 copies were not measured).
- ``"residual"``: for actions that are a residual around a teacher's (an AeBS env with ``hint_residual_m``),
  measured on 4 copies, where it is the defaults at one gradient step per vector step (docs/ALGORITHMS.md,
  "Hypothesis: counterfactual actions from the simulator"): a short horizon (``gamma=0.5``), a pull of the actors
  towards the zero residual, i.e. the teacher (``actor_reg_coef=1``), and a critic warm-up of 2,500 gradient steps
  (``actor_learning_starts``). Stated for one copy (one gradient step every 4 env steps), so that
  ``get_preset("residual", n_envs=4)`` is the measured setting. With the defaults the learner ends level with its
  teacher; with this preset above it, on every budget measured.

:func:`get_preset` with ``n_envs`` keeps a preset's gradient steps per env step on a VecEnv of ``n_envs`` copies
(:func:`per_copies`); the built-in presets are stated for one copy.

The paper's preset leaves what Table 2 does not name (gradient clipping among them) at these defaults. ReLU is the
policies' default activation, so no preset names it (a class is not JSON).

Tuned presets are data files shipped in ``sb3_hcmix/presets/tuned/<algo>.json`` (written by
``sb3-hcmix tune --export-best``; read here, without importing the tuning package)::

    {"algo": "hcmix", "config": {...AeBSConfig fields...}, "hyperparams": {...constructor keywords...},
     "value": 1.23, "study": "hcmix-default", "trial": 5, "params": {...}, ...}

A bare JSON object (without ``hyperparams``) is a preset file too; ``.yml`` / ``.yaml`` files are read as YAML
(rl-baselines3-zoo's hyperparameter files).

A ``learning_rate`` spelled ``"lin_<rate>"`` (rl-baselines3-zoo's spelling) decays linearly from that rate to 0 over
``learn()``: :func:`learning_rate_schedule` turns it into SB3's ``LinearSchedule``, and HCMIX/QMIX/VDN-DDPG and
:func:`experiments.algorithms.build_model` (for every algorithm) take it so.

Earlier versions spelled two keys differently (``net_arch`` at the top level, ``noise_std`` for the noise scale);
:func:`normalize_preset` reads them, so preset files, run directories and studies written before still load.

Usage::

    model = HCMIXDDPG("MlpPolicy", env, **get_preset("paper"))
"""

from __future__ import annotations

import copy
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "learning_rate": 0.01,
        "tau": 0.5,
        "epsilon": 0.1,
        "buffer_size": 10_000,
        "batch_size": 256,
        "gamma": 0.99,
        "learning_starts": 1_000,
        "action_noise_sigma": 0.1,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "default": {
        "learning_rate": 1e-3,
        "tau": 0.001,
        "epsilon": 0.0,
        "buffer_size": 100_000,
        "batch_size": 256,
        "gamma": 0.99,
        "learning_starts": 1_000,
        "train_freq": 1,
        "gradient_steps": 1,
        "action_noise_sigma": 0.1,
        "max_grad_norm": 0.5,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
}
PRESETS["mpe"] = {
    **copy.deepcopy(PRESETS["default"]),
    "train_freq": 4,
    "policy_delay": 2,
    "target_policy_noise": 0.2,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 2},
    "gamma": 0.95,
    "tau": 0.005,
    "clip_td_target": True,
}

PRESETS["residual"] = {
    **copy.deepcopy(PRESETS["default"]),
    "train_freq": 4,
    "gamma": 0.5,
    "actor_reg_coef": 1.0,
    "actor_learning_starts": 2_500,
}

PRESETS["resampled"] = {
    **copy.deepcopy(PRESETS["default"]),
    "train_freq": 4,
    "policy_delay": 2,
    "target_policy_noise": 0.2,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 2, "critic_layer_norm": True},
}

#: Presets whose measured settings on n > 1 copies are not their one-copy settings (stated for one copy as well;
#: :func:`get_preset` scales them to the copies).
MANY_COPIES: dict[str, dict[str, Any]] = {
    "resampled": {**copy.deepcopy(PRESETS["default"]), "train_freq": 4},
}

#: Directory of the shipped tuned presets (package data).
TUNED_DIR = Path(__file__).resolve().parent / "tuned"
#: Suffixes read as YAML (rl-baselines3-zoo's hyperparameter files); anything else is JSON.
YAML_SUFFIXES = (".yml", ".yaml")


#: Prefix of a linearly decaying learning rate in a preset (rl-baselines3-zoo's spelling: ``"lin_1e-3"``).
LINEAR_PREFIX = "lin_"


def learning_rate_schedule(value: Any, parameter: str = "learning_rate") -> Any:
    """A preset's ``learning_rate`` (or another scheduled coefficient, ``parameter``) as the algorithm takes it.

    ``"lin_<float>"`` becomes SB3's :class:`~stable_baselines3.common.utils.LinearSchedule` from that rate at the start
    of ``learn()`` to 0 at its end (what rl-baselines3-zoo's ``lin_`` does); anything else is returned as it is.

    Raises:
        ValueError: a ``lin_`` string whose rate is not a finite number > 0.
    """
    if not (isinstance(value, str) and value.startswith(LINEAR_PREFIX)):
        return value
    try:
        start = float(value[len(LINEAR_PREFIX):])
    except ValueError:
        start = float("nan")
    if not (math.isfinite(start) and start > 0):
        raise ValueError(f"hyperparameter {parameter}={value!r}: a linear schedule must be 'lin_<value>' with a "
                         "finite value > 0, e.g. 'lin_1e-3'")
    from stable_baselines3.common.utils import LinearSchedule  # presets stay readable without SB3 loaded

    return LinearSchedule(start, 0.0, 1.0)


def get_preset(name: str, n_envs: int = 1) -> dict[str, Any]:
    """A fresh copy of the keyword arguments of a built-in HCMIX/QMIX/VDN-DDPG preset.

    :param name: ``"paper"``, ``"default"``, ``"mpe"``, ``"resampled"`` or ``"residual"``.
    :param n_envs: copies of the env the model trains on; the preset's gradient steps per env step are kept
        (:func:`per_copies`), and a preset measured differently on many copies (:data:`MANY_COPIES`) gives those
        settings for ``n_envs > 1``. With the default 1 the preset is returned as it is stated.
    :return: Keyword arguments accepted by :class:`sb3_hcmix.HCMIXDDPG` (a deep copy: safe to modify).
    :raises ValueError: On an unknown name, or an ``n_envs`` that cannot keep the preset's ratio.
    """
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    base = MANY_COPIES[name] if name in MANY_COPIES and n_envs != 1 else PRESETS[name]
    return per_copies(base, n_envs)  # which checks n_envs


def per_copies(preset: Mapping[str, Any], n_envs: int) -> dict[str, Any]:
    """A copy of ``preset`` (stated for one env copy) with the same gradient steps per env step on ``n_envs`` copies.

    SB3's ``train_freq`` counts steps of the VecEnv, each of which is ``n_envs`` env steps, so a preset's one-copy
    ``train_freq=f, gradient_steps=g`` becomes ``train_freq=1, gradient_steps=n_envs * g / f`` when that is a whole
    number, else ``train_freq=f / (n_envs * g), gradient_steps=1`` (e.g. ``train_freq=4`` on 16 copies: 4 gradient
    steps per vector step). ``n_envs=1`` returns the copy unchanged.

    Raises:
        TypeError: ``n_envs`` not an int, or the preset's ``train_freq`` / ``gradient_steps`` not ints.
        ValueError: ``n_envs < 1``, or no whole ``train_freq`` / ``gradient_steps`` keeps the ratio.
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, int):
        raise TypeError(f"n_envs must be an int, got {type(n_envs).__name__}")
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    out = copy.deepcopy(dict(preset))
    if n_envs == 1:
        return out
    freq, steps = out.get("train_freq", 1), out.get("gradient_steps", 1)
    if any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in (freq, steps)):
        raise TypeError(f"per_copies needs an int train_freq and gradient_steps >= 1 (env steps), got "
                        f"train_freq={freq!r}, gradient_steps={steps!r}")
    updates, rem = divmod(n_envs * steps, freq)
    if updates >= 1 and rem == 0:
        out["train_freq"], out["gradient_steps"] = 1, updates
        return out
    every, rem = divmod(freq, n_envs * steps)
    if rem == 0:
        out["train_freq"], out["gradient_steps"] = every, 1
        return out
    raise ValueError(f"n_envs={n_envs}: no whole train_freq and gradient_steps give the preset's {steps} gradient "
                     f"step(s) every {freq} env steps on {n_envs} copies; pick n_envs dividing or divided by "
                     f"{freq // math.gcd(freq, steps)}")


# ============================================================================================== spelling
def normalize_preset(hyperparams: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``hyperparams`` in the preset format: earlier spellings become constructor keywords.

    ``noise_std`` -> ``action_noise_sigma``; a top-level ``net_arch`` -> ``policy_kwargs["net_arch"]``.

    Raises:
        TypeError: if ``hyperparams`` (or its ``policy_kwargs``) is not a mapping.
        ValueError: if both spellings of one key are given with different values.
    """
    if not isinstance(hyperparams, Mapping):
        raise TypeError(f"hyperparameters must be a mapping (JSON object), got {type(hyperparams).__name__}")
    out = copy.deepcopy(dict(hyperparams))
    if "noise_std" in out:
        value = out.pop("noise_std")
        if "action_noise_sigma" in out and out["action_noise_sigma"] != value:
            raise ValueError(f"hyperparameters give noise_std={value!r} and action_noise_sigma="
                             f"{out['action_noise_sigma']!r}: one noise scale, please (noise_std is its old name)")
        out["action_noise_sigma"] = value
    if "net_arch" in out:
        value = out.pop("net_arch")
        policy_kwargs = out.get("policy_kwargs")
        if policy_kwargs is None:
            policy_kwargs = {}
        if not isinstance(policy_kwargs, Mapping):
            raise TypeError(f"policy_kwargs must be a mapping (JSON object), got {type(policy_kwargs).__name__}")
        policy_kwargs = dict(policy_kwargs)
        if "net_arch" in policy_kwargs and policy_kwargs["net_arch"] != value:
            raise ValueError(f"hyperparameters give net_arch={value!r} and policy_kwargs['net_arch']="
                             f"{policy_kwargs['net_arch']!r}: one network, please")
        policy_kwargs["net_arch"] = value
        out["policy_kwargs"] = policy_kwargs
    return out


# ============================================================================================== files
def merge_hyperparams(base: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """``base`` with ``overrides`` on top (a copy); ``policy_kwargs`` dicts are merged key by key, not replaced.

    The one merge of a hyperparameter set with pinned / command-line values (``--params``, ``tune --set``).
    """
    out = normalize_preset(base)
    for key, value in normalize_preset(overrides or {}).items():
        if key == "policy_kwargs" and isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = {**out[key], **copy.deepcopy(dict(value))}
        else:
            out[key] = copy.deepcopy(value)
    return out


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
    ``hyperparams`` is returned as written (see :func:`load_preset_file` for the normalized set).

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


def load_preset_file(path: str | os.PathLike[str], algo: str | None = None) -> dict[str, Any]:
    """The hyperparameter set of a preset file (an export of ``tune --export-best``, or a bare dict), normalized.

    Args:
        path: the JSON / YAML file.
        algo: if given and the file names an algorithm, they must agree.

    Raises:
        FileNotFoundError, ValueError: missing file, bad JSON, or a preset of another algorithm.
    """
    data = read_preset_file(path)
    if algo is not None and data.get("algo") not in (None, algo):
        raise ValueError(f"hyperparameter file {str(path)!r} is a preset for {data['algo']!r}, not for {algo!r}")
    try:
        return normalize_preset(data["hyperparams"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hyperparameter file {str(path)!r}: {exc}") from None


def available_tuned_presets() -> list[str]:
    """Algorithms with a shipped tuned preset."""
    return sorted(p.stem for p in TUNED_DIR.glob("*.json"))


def tuned_preset_path(algo: str) -> Path:
    """Where the shipped tuned preset of ``algo`` is (whether or not it exists)."""
    return TUNED_DIR / f"{algo}.json"


def load_tuned_preset(algo: str) -> dict[str, Any]:
    """The shipped tuned hyperparameters of ``algo`` (``sb3_hcmix/presets/tuned/<algo>.json``).

    Raises:
        ValueError: if no tuned preset is shipped for ``algo`` (the message lists those that are).
    """
    path = tuned_preset_path(algo)
    if not path.is_file():
        raise ValueError(
            f"no tuned preset for {algo!r}; tuned presets exist for {available_tuned_presets()} "
            f"(make one: sb3-hcmix tune --algo {algo} --max-trials N, then --export-best --out {path})"
        )
    return load_preset_file(path, algo=algo)



def tuned_config_note(source: str, algo: str, config: Mapping[str, Any], n_envs: int | None = None) -> str | None:
    """A warning when a tuned preset is used on a configuration other than the one it was tuned on, else ``None``.

    A preset file records the configuration of its study (``"config"``); hyperparameters tuned with the paper's
    observation (``obs_mode="paper"``, positions only) are not known to suit the local observation, and the shipped
    QMIX and DDPG presets were tuned that way (the HCMIX one in the local mode on 16 copies; docs/TUNING.md). Only the fields the file records and ``config`` holds are
    compared (``config`` as a mapping, e.g. ``dataclasses.asdict(AeBSConfig(...))``: the plugin core never imports
    the environment package).

    Args:
        source: the preset source as the command line names it (``"tuned"``, a file path, or a built-in name: built-in
            presets record no configuration, so they give ``None``).
        algo: the algorithm whose tuned preset ``"tuned"`` means.
        config: the run's environment configuration, field -> value.
        n_envs: the run's env copies, compared with the study's (``budget.n_envs``, 1 in files of earlier versions)
            when given: ``train_freq`` and ``gradient_steps`` count steps of all copies at once, so the same preset on
            another number of copies makes another number of updates per env step.
    """
    if source == "tuned":
        path = tuned_preset_path(algo)
    elif source in PRESETS or not Path(source).is_file():
        return None
    else:
        path = Path(source)
    if not path.is_file():
        return None
    doc = read_preset_file(path)
    recorded = doc.get("config")
    if not isinstance(recorded, Mapping):
        return None
    first = sorted(recorded, key=lambda k: (k != "obs_mode", k))  # the observation matters most: named first
    differ = [f"{k}={recorded[k]!r} (this run: {config[k]!r})" for k in first if k in config and recorded[k] != config[k]]
    budget = doc.get("budget")
    tuned_n_envs = budget.get("n_envs", 1) if isinstance(budget, Mapping) else None
    if n_envs is not None and tuned_n_envs is not None and tuned_n_envs != n_envs:
        differ.insert(0, f"n_envs={tuned_n_envs!r} (this run: {n_envs!r})")
    if not differ:
        return None
    shown = ", ".join(differ[:4]) + (f" and {len(differ) - 4} more" if len(differ) > 4 else "")
    return f"the {algo} preset {str(path)!r} was tuned on another configuration: {shown}"


__all__ = [
    "PRESETS",
    "TUNED_DIR",
    "available_tuned_presets",
    "get_preset",
    "load_preset_file",
    "load_tuned_preset",
    "merge_hyperparams",
    "normalize_preset",
    "read_preset_file",
    "tuned_config_note",
    "tuned_preset_path",
]
