"""One registry for every algorithm the project compares: build a model from a name, a config and hyperparameters.

The experiments (``experiments``) and the tuning studies (``tuning``) both go through
:func:`build_model`, so an algorithm is configured the same way everywhere.

A hyperparameter set is a flat dict of the SB3 constructor's keyword arguments plus three keys of our own:

- ``net_arch``: list of hidden sizes, put into ``policy_kwargs["net_arch"]``;
- ``noise_std``: standard deviation of Gaussian action noise (0 disables it);
- ``policy_kwargs``: merged with the above (HCMIX-DDPG's mixer sizes live here).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from env import AeBSConfig
from sb3_hcmix.aebs_vec_env import make_aebs_vec_env
from sb3_hcmix.presets import get_preset as get_hcmix_preset

#: The paper's four multi-agent algorithms (Figs. 3–7 compare these).
PAPER_ALGOS = ("hcmix", "qmix", "vdn", "iddpg")
#: Stock single-agent SB3 algorithms on the joint env (centralised baselines).
CENTRALIZED_ALGOS = ("ddpg", "td3", "sac")
ALGOS = PAPER_ALGOS + CENTRALIZED_ALGOS
MIXER_OF = {"hcmix": "hgcn", "qmix": "qmix", "vdn": "vdn"}
DISPLAY_NAMES = {
    "hcmix": "HCMIX-DDPG",
    "qmix": "QMIX-DDPG",
    "vdn": "VDN-DDPG",
    "iddpg": "IDDPG",
    "ddpg": "DDPG (joint)",
    "td3": "TD3 (joint)",
    "sac": "SAC (joint)",
}

def _registry_format(kwargs: dict[str, Any]) -> dict[str, Any]:
    """HCMIXDDPG keyword arguments -> a hyperparameter set of this module (JSON-serialisable)."""
    out = copy.deepcopy(kwargs)
    policy_kwargs = out.pop("policy_kwargs", {})
    out["net_arch"] = list(policy_kwargs["net_arch"])  # ReLU is the default activation of every algorithm here
    out["noise_std"] = out.pop("action_noise_sigma")
    return out


#: One source of defaults: the mixing learners' "default" is HCMIXDDPG's constructor defaults
#: (:data:`sb3_hcmix.presets.PRESETS`), and every other algorithm takes the same values of the arguments it shares.
_MIXING_DEFAULT: dict[str, Any] = _registry_format(get_hcmix_preset("default"))
_COMMON_DEFAULT: dict[str, Any] = {
    k: _MIXING_DEFAULT[k]
    for k in ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq",
              "gradient_steps", "net_arch")
}

#: Paper Table 2 (hidden [64, 64] ReLU, Adam lr 0.01 / 0.01, tau 0.5, eps 0.1, replay 10,000, batch 256), from the
#: single source :data:`sb3_hcmix.presets.PRESETS`; the other algorithms take the same values except the
#: mixing learners' epsilon and warm-up (they keep SB3's own warm-up).
_PAPER_MIXING: dict[str, Any] = _registry_format(get_hcmix_preset("paper"))
_PAPER: dict[str, Any] = {k: v for k, v in _PAPER_MIXING.items() if k not in ("epsilon", "learning_starts")}

_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {
        "hcmix": dict(_MIXING_DEFAULT),
        "qmix": dict(_MIXING_DEFAULT),
        "vdn": dict(_MIXING_DEFAULT),
        "iddpg": {**_COMMON_DEFAULT, "noise_std": _MIXING_DEFAULT["noise_std"]},
        "ddpg": {**_COMMON_DEFAULT, "noise_std": _MIXING_DEFAULT["noise_std"]},
        "td3": {**_COMMON_DEFAULT, "noise_std": _MIXING_DEFAULT["noise_std"]},
        "sac": {**_COMMON_DEFAULT},
    },
    "paper": {
        "hcmix": dict(_PAPER_MIXING),
        "qmix": dict(_PAPER_MIXING),
        "vdn": dict(_PAPER_MIXING),
        "iddpg": dict(_PAPER),
        "ddpg": dict(_PAPER),
        "td3": dict(_PAPER),
        "sac": {k: v for k, v in _PAPER.items() if k != "noise_std"},
    },
}


def display_name(name: str) -> str:
    """The readable name of an algorithm, or of a variant ``"<algo>+<obs_mode>"`` (e.g. ``"HCMIX-DDPG (local obs)"``)."""
    algo, _, mode = name.partition("+")
    base = DISPLAY_NAMES.get(algo, algo)
    return f"{base} ({mode} obs)" if mode else base


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo


def preset_hyperparams(algo: str, preset: str = "default") -> dict[str, Any]:
    """A copy of the named built-in preset ("default" or "paper"), or of a tuned preset shipped in ``tuning/presets``."""
    check_algo(algo)
    if preset in _PRESETS:
        return copy.deepcopy(_PRESETS[preset][algo])
    if preset == "tuned":
        from tuning.presets import load_tuned_preset

        return load_tuned_preset(algo)
    raise ValueError(f"preset must be one of {sorted(_PRESETS) + ['tuned']}, got {preset!r}")


def constructor_kwargs(algo: str, hyperparams: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The keyword arguments of the algorithm's class for a hyperparameter set (module docstring; ``None``: the
    "default" preset): ``net_arch`` goes into ``policy_kwargs``; for HCMIX/QMIX/VDN-DDPG ``noise_std`` becomes
    ``action_noise_sigma`` (0 when absent, as in :func:`build_model`) and ``mixer`` is set, so that
    ``HCMIXDDPG("MlpPolicy", env, **constructor_kwargs("qmix", hp))`` is the model :func:`build_model` builds.
    DDPG / TD3 / IDDPG keep ``noise_std`` (SB3 takes an ``ActionNoise`` object, which :func:`build_model` makes).
    """
    check_algo(algo)
    kwargs = preset_hyperparams(algo) if hyperparams is None else copy.deepcopy(dict(hyperparams))
    policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
    if "net_arch" in kwargs:
        policy_kwargs["net_arch"] = list(kwargs.pop("net_arch"))
    kwargs["policy_kwargs"] = policy_kwargs
    if algo in MIXER_OF:
        kwargs.setdefault("mixer", MIXER_OF[algo])
        kwargs["action_noise_sigma"] = float(kwargs.pop("noise_std", 0.0))
    return kwargs


def build_model(
    algo: str,
    config: AeBSConfig,
    hyperparams: dict[str, Any] | None = None,
    *,
    seed: int | None = None,
    n_envs: int = 1,
    device: str = "auto",
    tensorboard_log: str | None = None,
    verbose: int = 0,
) -> BaseAlgorithm:
    """Build an untrained model of ``algo`` on ``config``.

    Args:
        algo: one of :data:`ALGOS`.
        config: the environment.
        hyperparams: a hyperparameter set (module docstring); ``None`` means the "default" preset.
        seed: seed of the model and its env(s).
        n_envs: parallel env copies (for IDDPG: copies of the whole multi-agent env).
        device: torch device.
        tensorboard_log: directory for TensorBoard logs, or ``None``.
        verbose: SB3 verbosity.
    """
    check_algo(algo)
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    kwargs = constructor_kwargs(algo, hyperparams)
    policy_kwargs = kwargs.pop("policy_kwargs", {})
    noise_std = float(kwargs.pop("action_noise_sigma" if algo in MIXER_OF else "noise_std", 0.0))
    common = dict(seed=seed, device=device, tensorboard_log=tensorboard_log, verbose=verbose, policy_kwargs=policy_kwargs)

    if algo == "iddpg":
        from sb3_hcmix.iddpg import make_iddpg

        _noise(noise_std, 2)  # validates
        # make_iddpg draws independent noise per agent slot from its sigma.
        return make_iddpg(config, n_envs=n_envs, action_noise_sigma=noise_std, **common, **kwargs)

    # all copies in one batched simulation: the same transitions as n MultiAeBSJointEnvs (tested), one physics call
    env = make_aebs_vec_env(config, n_envs=n_envs, seed=seed)
    action_dim = 2 * config.n_aebs
    if algo in MIXER_OF:
        from sb3_hcmix.hcmix import HCMIXDDPG

        _noise(noise_std, action_dim)  # validates
        return HCMIXDDPG("MlpPolicy", env, action_noise_sigma=noise_std, **common, **kwargs)
    if algo == "sac":
        if noise_std:
            raise ValueError("noise_std does not apply to SAC (it explores with its own stochastic policy)")
        return SAC("MlpPolicy", env, **common, **kwargs)
    algo_class = {"ddpg": DDPG, "td3": TD3}[algo]
    return algo_class("MlpPolicy", env, action_noise=_noise(noise_std, action_dim), **common, **kwargs)


#: Arguments that build_model or the experiment sets itself: a hyperparameter set naming one would collide.
_RESERVED_KEYS = {
    "seed": "the run's seed", "device": "the run's device", "tensorboard_log": "build_model's tensorboard_log argument",
    "verbose": "build_model's verbose argument", "env": "the run's environment", "policy": "the algorithm",
    "n_envs": "build_model's n_envs argument", "_init_setup_model": "SB3 internals",
    "action_noise": "noise_std", "action_noise_sigma": "noise_std",
}
#: Values SB3 would accept at construction and fail on (or misuse) only later: (kind, lower, upper, lower open).
_RANGES: dict[str, tuple[type, float | None, float | None, bool]] = {
    "learning_rate": (float, 0.0, None, True),
    "tau": (float, 0.0, 1.0, True),
    "gamma": (float, 0.0, 1.0, False),
    "batch_size": (int, 1, None, False),
    "buffer_size": (int, 1, None, False),
    "learning_starts": (int, 0, None, False),
    "noise_std": (float, 0.0, None, False),
    "epsilon": (float, 0.0, 1.0, False),
}


def _check_range(key: str, value: Any) -> None:
    kind, low, high, open_low = _RANGES[key]
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) \
        and np.isfinite(value) and (kind is float or float(value).is_integer())
    if ok and low is not None:
        ok = value > low if open_low else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        what = "an integer" if kind is int else "a finite number"
        bounds = [f"{'>' if open_low else '>='} {low:g}" if low is not None else "", f"<= {high:g}" if high else ""]
        raise ValueError(f"hyperparameter {key}={value!r}: must be {what} {' and '.join(b for b in bounds if b)}")


def check_hyperparams(algo: str, config: AeBSConfig, hyperparams: Mapping[str, Any], timesteps: int = 1) -> None:
    """Build the model once, so that a bad hyperparameter set fails before a run, sweep or study starts.

    Raises:
        ValueError: one line naming the offending key and value (found by building the default set with each
            non-default key alone when the whole set does not build) and what went wrong.
    """
    check_algo(algo)
    if not isinstance(hyperparams, Mapping):
        raise TypeError(f"hyperparameters must be a mapping (JSON object), got {type(hyperparams).__name__}")
    for key, value in hyperparams.items():
        if key in _RESERVED_KEYS:
            raise ValueError(f"hyperparameter {key}={value!r}: not a hyperparameter (set by {_RESERVED_KEYS[key]})")
        if key in _RANGES:
            _check_range(key, value)

    def build(hp: Mapping[str, Any]) -> None:
        _total, sb3_hp = sb3_budget(algo, config, timesteps, hp)
        build_model(algo, config, sb3_hp, seed=0, device="cpu")

    try:
        build(hyperparams)
        return
    except Exception as exc:  # SB3 raises TypeError, ValueError, AssertionError, ... naming no key
        error = exc
    default = preset_hyperparams(algo)
    for key, value in hyperparams.items():
        if key in default and default[key] == value:
            continue
        try:
            build({**default, key: value})
        except Exception as exc:
            raise ValueError(f"hyperparameter {key}={value!r}: {_one_line(exc)}") from None
    raise ValueError(f"hyperparameters of {algo} do not build a model: {_one_line(error)}") from None


def _one_line(exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [""])[0]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def merge_hyperparams(base: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """``base`` with ``overrides`` on top (a copy); ``policy_kwargs`` dicts are merged key by key, not replaced.

    The one merge of a hyperparameter set with pinned / command-line values (``--params``, ``tune --set``).
    """
    out = copy.deepcopy(dict(base))
    for key, value in dict(overrides or {}).items():
        if key == "policy_kwargs" and isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = {**out[key], **copy.deepcopy(dict(value))}
        else:
            out[key] = copy.deepcopy(value)
    return out


def no_learning_warning(algo: str, timesteps: int, hyperparams: Mapping[str, Any]) -> str | None:
    """A warning when ``timesteps`` (environment steps) <= ``learning_starts``: no gradient step would run."""
    check_algo(algo)
    starts = hyperparams.get("learning_starts", 100)  # 100: SB3's default for every off-policy algorithm here
    if isinstance(starts, (int, float)) and not isinstance(starts, bool) and timesteps <= starts:
        return (f"warning: timesteps {timesteps} <= learning_starts {starts:g}: no gradient step will run and the "
                f"model stays untrained (train longer, or lower it, e.g. --params learning_starts={max(1, timesteps // 5)})")
    return None


def load_model(algo: str, path: str, device: str = "auto") -> BaseAlgorithm:
    """Load a model saved by ``model.save(path)`` for ``algo`` (without an env; predict works)."""
    check_algo(algo)
    if algo in MIXER_OF:
        from sb3_hcmix.hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG

        # the class of the algorithm's mixer: a file of another mixer is refused, not run under the wrong name
        return {"hcmix": HCMIXDDPG, "qmix": QMIXDDPG, "vdn": VDNDDPG}[algo].load(path, device=device)
    from sb3_hcmix.utils import read_model_file

    cls = {"iddpg": DDPG, "ddpg": DDPG, "td3": TD3, "sac": SAC}[algo]
    data, _saved = read_model_file(path)  # one-line errors for a missing or damaged file
    expected = cls.policy_aliases["MlpPolicy"]
    if not (isinstance(data["policy_class"], type) and issubclass(data["policy_class"], expected)):
        raise TypeError(f"{path} holds a {getattr(data['policy_class'], '__name__', '?')} model, not a "
                        f"{DISPLAY_NAMES[algo]} one ({expected.__name__})")
    return cls.load(path, device=device)


def _noise(std: float, dim: int) -> NormalActionNoise | None:
    if std < 0 or not np.isfinite(std):
        raise ValueError(f"noise_std must be a finite number >= 0, got {std!r}")
    return NormalActionNoise(np.zeros(dim), np.full(dim, std)) if std > 0 else None


def sb3_budget(algo: str, config: AeBSConfig, timesteps: int, hyperparams: Mapping[str, Any]) -> tuple[int, dict]:
    """SB3 ``total_timesteps`` and the hyperparameters as SB3 must see them, for ``timesteps`` env steps.

    Only IDDPG differs: its SB3 counters run in agent slots (one env step is ``n_aebs`` SB3 timesteps), so the
    budget, ``learning_starts`` and ``buffer_size`` are scaled by ``n_aebs`` to keep every algorithm on the same
    environment-step footing. Experiments and tuning studies both convert through here.

    :param algo: Algorithm name.
    :param config: The environment configuration.
    :param timesteps: Environment steps of training (per env copy).
    :param hyperparams: Hyperparameters in environment-step units (a copy is returned, the input is untouched).
    :return: ``(total_timesteps for one env copy, hyperparameters for build_model)``.
    """
    hp = copy.deepcopy(dict(hyperparams))
    if check_algo(algo) != "iddpg":
        return int(timesteps), hp
    m = config.n_aebs
    hp["learning_starts"] = int(hp.get("learning_starts", 100)) * m  # 100: SB3 DDPG's default
    hp["buffer_size"] = int(hp.get("buffer_size", 1_000_000)) * m
    return int(timesteps) * m, hp


def steps_per_env_step(algo: str, config: AeBSConfig) -> int:
    """SB3 timesteps per environment step (``n_aebs`` agent slots for IDDPG, 1 otherwise)."""
    return config.n_aebs if check_algo(algo) == "iddpg" else 1
