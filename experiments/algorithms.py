"""One registry for every algorithm the project compares: build a model from a name, a config and a preset.

The experiments (``experiments``) and the tuning studies (``tuning``) both go through :func:`build_model`, so an
algorithm is configured the same way everywhere.

A preset (:mod:`sb3_hcmix.presets`) is the keyword arguments of the algorithm's class as JSON data:
``VDNDDPG("MlpPolicy", env, **resolve_preset("vdn", "tuned"))`` is the model ``build_model("vdn", ...)`` builds. The
classes: HCMIX/QMIX/VDN-DDPG (``sb3_hcmix.hcmix``), ``sb3_hcmix.iddpg.make_iddpg``, ``sb3_hcmix.ippo.make_ippo``
and ``sb3_hcmix.isac.make_isac`` (SB3's DDPG, PPO and SAC with parameter sharing), SB3's ``DDPG`` / ``TD3`` /
``SAC``; for DDPG and TD3 ``action_noise_sigma`` stands for ``NormalActionNoise`` of that scale (their constructors
take an object), and a ``learning_rate`` spelled ``"lin_<float>"`` (rl-baselines3-zoo's spelling) stands for a rate
decaying linearly from that value to 0 over ``learn()`` (:func:`learning_rate_schedule`). A key the preset leaves out
takes the class's default. :func:`resolve_preset` is the one place where a preset name or file becomes such a set.

Two keys are the experiment's, not the class's: ``demonstration_steps`` (an int, 0: none) and
``demonstration_sites`` (``"kmeans_snapped"`` or ``"kmeans"``) fill a mixing learner's replay buffer, before
learning, with that many env steps of the energy-aware heuristic flying to those sites
(:func:`env.evaluation.energy_aware_vec_policy`, :meth:`sb3_hcmix.HCMIXDDPG.add_demonstrations`); ``bc_coef``
then adds a behaviour-cloning term on them.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from env import AeBSConfig, MultiAeBSParallelEnv
from env.evaluation import DEMONSTRATION_SITES, energy_aware_vec_policy
from env.vec_env import make_aebs_vec_env
from sb3_hcmix.presets import (
    LINEAR_PREFIX,
    learning_rate_schedule,
    load_tuned_preset,
    merge_hyperparams,
    normalize_preset,
    read_preset_file,
)
from sb3_hcmix.presets import get_preset as get_hcmix_preset

#: The paper's four multi-agent algorithms (Figs. 3–7 compare these).
PAPER_ALGOS = ("hcmix", "qmix", "vdn", "iddpg")
#: Baselines with one policy shared by all agents that are not the paper's (SuperSuit parameter sharing).
SHARED_POLICY_ALGOS = ("ippo", "isac")
#: Stock single-agent SB3 algorithms on the joint env (centralised baselines).
CENTRALIZED_ALGOS = ("ddpg", "td3", "sac")
ALGOS = PAPER_ALGOS + SHARED_POLICY_ALGOS + CENTRALIZED_ALGOS
#: Algorithms whose SB3 model counts one timestep per agent slot (one env step is ``n_aebs`` SB3 timesteps).
PER_AGENT_SLOT_ALGOS = ("iddpg", "ippo", "isac")
MIXER_OF = {"hcmix": "hgcn", "qmix": "qmix", "vdn": "vdn"}
DISPLAY_NAMES = {
    "hcmix": "HCMIX-DDPG",
    "qmix": "QMIX-DDPG",
    "vdn": "VDN-DDPG",
    "iddpg": "IDDPG",
    "ippo": "IPPO",
    "isac": "ISAC",
    "ddpg": "DDPG (joint)",
    "td3": "TD3 (joint)",
    "sac": "SAC (joint)",
}
#: Names of the built-in presets; ``"tuned"`` and a file name are the other sources :func:`resolve_preset` reads.
#: ``"long"`` is derived from the tuned presets (:func:`long_run_preset`), ``"resampled"`` (changing layouts) and
#: ``"residual"`` (residual actions around a site hint) are :func:`sb3_hcmix.get_preset`'s, for the mixing learners
#: only, the others are :data:`_BUILTIN`.
BUILTIN_PRESETS = ("default", "paper", "long", "resampled", "residual")

#: One source of defaults: the mixing learners' "default" is HCMIXDDPG's constructor defaults
#: (:data:`sb3_hcmix.presets.PRESETS`), and every other algorithm takes the same values of the arguments it shares.
_MIXING_DEFAULT: dict[str, Any] = get_hcmix_preset("default")
_COMMON_DEFAULT: dict[str, Any] = {
    k: _MIXING_DEFAULT[k]
    for k in ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq",
              "gradient_steps", "policy_kwargs")
}
_NOISE_DEFAULT = {"action_noise_sigma": _MIXING_DEFAULT["action_noise_sigma"]}

#: Paper Table 2 (hidden [64, 64] ReLU, Adam lr 0.01 / 0.01, tau 0.5, eps 0.1, replay 10,000, batch 256), from the
#: single source :data:`sb3_hcmix.presets.PRESETS`; the other algorithms take the same values except the
#: mixing learners' epsilon and warm-up (they keep SB3's own warm-up).
_PAPER_MIXING: dict[str, Any] = get_hcmix_preset("paper")
_PAPER: dict[str, Any] = {k: v for k, v in _PAPER_MIXING.items() if k not in ("epsilon", "learning_starts")}

#: IPPO's "default": SB3's PPO values, except a rollout of one AeBS episode per copy (``n_steps`` 50 =
#: ``AeBSConfig.max_steps``; SB3's 2048 per slot would hold 2048 * n_copies * M transitions), minibatches of 500
#: transitions (one per rollout on one copy of M = 10), and the other learners' widths [64, 64]. The paper has no
#: PPO baseline, so its "paper" preset is this one too.
_IPPO_DEFAULT: dict[str, Any] = {
    "learning_rate": 3e-4, "n_steps": 50, "batch_size": 500, "n_epochs": 10, "gamma": _MIXING_DEFAULT["gamma"],
    "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0, "max_grad_norm": 0.5,
    "policy_kwargs": copy.deepcopy(_MIXING_DEFAULT["policy_kwargs"]),
}

_BUILTIN: dict[str, dict[str, dict[str, Any]]] = {
    "default": {
        "hcmix": dict(_MIXING_DEFAULT),
        "qmix": dict(_MIXING_DEFAULT),
        "vdn": dict(_MIXING_DEFAULT),
        "iddpg": {**_COMMON_DEFAULT, **_NOISE_DEFAULT},
        "ippo": copy.deepcopy(_IPPO_DEFAULT),
        "isac": {**_COMMON_DEFAULT},
        "ddpg": {**_COMMON_DEFAULT, **_NOISE_DEFAULT},
        "td3": {**_COMMON_DEFAULT, **_NOISE_DEFAULT},
        "sac": {**_COMMON_DEFAULT},
    },
    "paper": {
        "hcmix": dict(_PAPER_MIXING),
        "qmix": dict(_PAPER_MIXING),
        "vdn": dict(_PAPER_MIXING),
        "iddpg": dict(_PAPER),
        "ippo": copy.deepcopy(_IPPO_DEFAULT),
        "isac": {k: v for k, v in _PAPER.items() if k != "action_noise_sigma"},
        "ddpg": dict(_PAPER),
        "td3": dict(_PAPER),
        "sac": {k: v for k, v in _PAPER.items() if k != "action_noise_sigma"},
    },
}


#: ``"long"``: the tuned keywords whose learning rate decays (:func:`long_run_preset`). VDN-DDPG takes HCMIX-DDPG's
#: tuned keywords (the paper-budget results were measured with them; its own study's are level with them at 20,000
#: steps, docs/TUNING.md), IDDPG and ISAC ten updates per vector step (docs/ALGORITHMS.md, "Why IDDPG ends below
#: random"; every good trial of both studies makes 6-15, docs/TUNING.md).
_LONG_BASE = {"hcmix": "hcmix", "qmix": "qmix", "vdn": "hcmix"}
_LONG_EXTRA: dict[str, dict[str, Any]] = {"iddpg": {"gradient_steps": 10}, "isac": {"gradient_steps": 10}}


def long_run_preset(algo: str) -> dict[str, Any]:
    """The ``"long"`` preset of ``algo``: for runs of ~100,000 steps on 16 copies (``compare --budget paper``).

    A constant rate tuned over 20,000 steps loses seeds later on, and a rate decaying linearly to 0 over the run
    keeps them (docs/RESULTS.md, "Long runs"); so ``"long"`` is the tuned keywords of HCMIX-DDPG (also for VDN-DDPG)
    and QMIX-DDPG, and the defaults of every other algorithm (their tuned presets do not learn in the local mode), with
    the learning rate spelled ``lin_<rate>``. IDDPG and ISAC also make ten updates per vector step.
    """
    check_algo(algo)
    base = load_tuned_preset(_LONG_BASE[algo]) if algo in _LONG_BASE else copy.deepcopy(_BUILTIN["default"][algo])
    base.update(copy.deepcopy(_LONG_EXTRA.get(algo, {})))
    rate = base["learning_rate"]
    if not (isinstance(rate, str) and rate.startswith(LINEAR_PREFIX)):  # a tuned file may decay its rate already
        base["learning_rate"] = f"{LINEAR_PREFIX}{rate!r}"
    return base


def preset_origin(algo: str, source: str) -> tuple[str, str]:
    """(source, algorithm) of the preset file that ``source`` takes ``algo``'s keywords from, for
    :func:`sb3_hcmix.presets.tuned_config_note`: ``long`` is a tuned preset with its rate decaying, so it was tuned
    where that preset was (VDN-DDPG's ``long`` is HCMIX-DDPG's tuned file); any other source is its own origin."""
    if source == "long" and algo in _LONG_BASE:
        return "tuned", _LONG_BASE[algo]
    return source, algo


def display_name(name: str) -> str:
    """The readable name of an algorithm, or of a variant ``"<algo>+<obs_mode>"`` (e.g. ``"HCMIX-DDPG (local obs)"``)."""
    algo, _, mode = name.partition("+")
    base = DISPLAY_NAMES.get(algo, algo)
    return f"{base} ({mode} obs)" if mode else base


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    return algo


def resolve_preset(algo: str, source: str = "default", *, n_envs: int = 1) -> dict[str, Any]:
    """The preset of ``algo`` from ``source`` (a fresh copy, in the preset format of the module docstring).

    ``source`` is a built-in name (``default``, ``paper``, ``long``: :func:`long_run_preset`; ``resampled``:
    ``sb3_hcmix.get_preset("resampled", n_envs=n_envs)``, for HCMIX/QMIX/VDN-DDPG on layouts that change every
    episode: its settings for ``n_envs`` copies; the other built-ins ignore ``n_envs``), ``tuned`` (the shipped
    ``sb3_hcmix/presets/tuned/<algo>.json``) or a JSON / YAML file: an export of ``sb3-hcmix tune --export-best``
    (complete, for one algorithm), a bare hyperparameter dict (applied to every algorithm, over ``default``), or
    ``{"<algo>": {...}, ...}`` (per algorithm, each over ``default``; algorithms the file does not name get
    ``default``). Keys spelled as earlier versions did (``noise_std``, a top-level ``net_arch``) are read too.

    Raises:
        ValueError / FileNotFoundError: unknown algorithm or source, unreadable file, or a preset of another algorithm.
    """
    check_algo(algo)
    if source in _BUILTIN:
        return copy.deepcopy(_BUILTIN[source][algo])
    if source in ("resampled", "residual"):
        if algo not in MIXER_OF:
            where = "on changing layouts" if source == "resampled" else "with residual actions"
            raise ValueError(f"preset {source!r} is for {list(MIXER_OF)} (measured {where}), not {algo!r}; use "
                             "default, tuned or a file")
        return get_hcmix_preset(source, n_envs=n_envs)
    if source == "long":
        return long_run_preset(algo)
    if source == "tuned":
        return load_tuned_preset(algo)
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"a preset must be one of {[*BUILTIN_PRESETS, 'tuned']} or an existing JSON or "
                                f"YAML file; {source!r} is none of these")
    doc = read_preset_file(path)
    data = doc["hyperparams"]
    try:
        if any(k in ALGOS for k in data):
            own = data.get(algo)
            if own is None:
                return resolve_preset(algo)
            if not isinstance(own, dict):
                raise ValueError(f"entry {algo!r} must be a JSON object")
            return merge_hyperparams(resolve_preset(algo), own)
        if "algo" in doc:  # an export of ``tune --export-best``: complete, for one algorithm
            if doc["algo"] not in (None, algo):
                raise ValueError(f"it is a preset for {doc['algo']!r}, not for {algo!r}")
            return normalize_preset(data)
        return merge_hyperparams(resolve_preset(algo), data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hyperparameter file {source!r}: {exc}") from None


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
        hyperparams: a preset (module docstring; earlier spellings are read too); ``None`` means "default".
        seed: seed of the model and its env(s).
        n_envs: parallel env copies (for IDDPG, IPPO and ISAC: copies of the whole multi-agent env).
        device: torch device.
        tensorboard_log: directory for TensorBoard logs, or ``None``.
        verbose: SB3 verbosity.
    """
    check_algo(algo)
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")
    kwargs = normalize_preset(resolve_preset(algo) if hyperparams is None else hyperparams)
    for key in ("action_noise", "mixer", "mixer_class"):
        if key in kwargs:
            raise ValueError(f"hyperparameter {key}={kwargs[key]!r}: not a preset key (set by {_RESERVED_KEYS[key]})")
    if "learning_rate" in kwargs:
        kwargs["learning_rate"] = learning_rate_schedule(kwargs["learning_rate"])
    common = dict(seed=seed, device=device, tensorboard_log=tensorboard_log, verbose=verbose)
    # the experiment's keys (module docstring), taken out before any class sees them
    sites_given = "demonstration_sites" in kwargs
    demonstration_steps = kwargs.pop("demonstration_steps", 0)
    demonstration_sites = kwargs.pop("demonstration_sites", DEMONSTRATION_SITES[0])
    if (demonstration_steps or sites_given) and algo not in MIXER_OF:
        raise ValueError(f"hyperparameters demonstration_steps/demonstration_sites apply to {sorted(MIXER_OF)}, "
                         f"not {algo}")
    if demonstration_sites not in DEMONSTRATION_SITES:
        raise ValueError(f"hyperparameter demonstration_sites={demonstration_sites!r}: must be one of "
                         f"{list(DEMONSTRATION_SITES)}")

    if algo in PER_AGENT_SLOT_ALGOS:
        parallel_env = MultiAeBSParallelEnv(config)
        if algo in SHARED_POLICY_ALGOS:
            from sb3_hcmix.ippo import make_ippo
            from sb3_hcmix.isac import make_isac

            if "action_noise_sigma" in kwargs:
                raise ValueError(f"action_noise_sigma does not apply to {DISPLAY_NAMES[algo]} (it explores with its "
                                 "own stochastic policy)")
            make = {"ippo": make_ippo, "isac": make_isac}[algo]
            return make(parallel_env, n_copies=n_envs, **common, **kwargs)
        from sb3_hcmix.iddpg import make_iddpg

        if "action_noise_sigma" in kwargs:
            _noise(float(kwargs["action_noise_sigma"]), 2)  # validates
        # make_iddpg draws independent noise per agent slot from its sigma.
        return make_iddpg(parallel_env, n_copies=n_envs, **common, **kwargs)

    # all copies in one batched simulation: the same transitions as n MultiAeBSJointEnvs (tested), one physics call
    env = make_aebs_vec_env(config, n_envs=n_envs, seed=seed)
    action_dim = 2 * config.n_aebs
    if algo in MIXER_OF:
        from sb3_hcmix.hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG

        if "action_noise_sigma" in kwargs:
            _noise(float(kwargs["action_noise_sigma"]), action_dim)  # validates
        cls = {"hcmix": HCMIXDDPG, "qmix": QMIXDDPG, "vdn": VDNDDPG}[algo]
        model = cls("MlpPolicy", env, **common, **kwargs)
        if demonstration_steps:
            # the energy-aware heuristic's episodes in the replay buffer before learning (docs/ALGORITHMS.md)
            policy = energy_aware_vec_policy(model.env, demonstration_sites, seed=0 if seed is None else seed)
            model.add_demonstrations(policy, demonstration_steps)
        return model
    noise_std = float(kwargs.pop("action_noise_sigma", 0.0))
    if algo == "sac":
        if noise_std:
            raise ValueError("action_noise_sigma does not apply to SAC (it explores with its own stochastic policy)")
        return SAC("MlpPolicy", env, **common, **kwargs)
    algo_class = {"ddpg": DDPG, "td3": TD3}[algo]
    return algo_class("MlpPolicy", env, action_noise=_noise(noise_std, action_dim), **common, **kwargs)


#: Arguments that build_model or the experiment sets itself: a hyperparameter set naming one would collide.
_RESERVED_KEYS = {
    "seed": "the run's seed", "device": "the run's device", "tensorboard_log": "build_model's tensorboard_log argument",
    "verbose": "build_model's verbose argument", "env": "the run's environment", "policy": "the algorithm",
    "n_envs": "build_model's n_envs argument", "_init_setup_model": "SB3 internals",
    "action_noise": "action_noise_sigma (JSON cannot hold an ActionNoise)",
    "mixer": "the algorithm: hcmix, qmix or vdn", "mixer_class": "the algorithm: hcmix, qmix or vdn",
}
#: Values SB3 would accept at construction and fail on (or misuse) only later: (kind, lower, upper, lower open).
_RANGES: dict[str, tuple[type, float | None, float | None, bool]] = {
    "learning_rate": (float, 0.0, None, True),
    "tau": (float, 0.0, 1.0, True),
    "gamma": (float, 0.0, 1.0, False),
    "batch_size": (int, 1, None, False),
    "buffer_size": (int, 1, None, False),
    "learning_starts": (int, 0, None, False),
    "action_noise_sigma": (float, 0.0, None, False),
    "epsilon": (float, 0.0, 1.0, False),
    "demonstration_steps": (int, 0, None, False),
}


def _check_range(key: str, value: Any) -> None:
    if key == "learning_rate" and isinstance(value, str) and value.startswith(LINEAR_PREFIX):
        learning_rate_schedule(value)  # validates
        return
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
    hyperparams = normalize_preset(hyperparams)
    for key, value in hyperparams.items():
        if key in _RESERVED_KEYS:
            raise ValueError(f"hyperparameter {key}={value!r}: not a hyperparameter (set by {_RESERVED_KEYS[key]})")
        if key in _RANGES:
            _check_range(key, value)

    def build(hp: Mapping[str, Any]) -> None:
        _total, sb3_hp = to_sb3_units(algo, config, timesteps, hp)
        build_model(algo, config, sb3_hp, seed=0, device="cpu")

    try:
        build(hyperparams)
        return
    except Exception as exc:  # SB3 raises TypeError, ValueError, AssertionError, ... naming no key
        error = exc
    default = resolve_preset(algo)
    for key, value in hyperparams.items():
        if key in default and default[key] == value:
            continue
        try:
            build({**default, key: value})
        except Exception as exc:
            if str(exc).startswith(f"hyperparameter {key}="):  # already names it
                raise ValueError(str(exc)) from None
            raise ValueError(f"hyperparameter {key}={value!r}: {_one_line(exc)}") from None
    raise ValueError(f"hyperparameters of {algo} do not build a model: {_one_line(error)}") from None


def _one_line(exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [""])[0]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def no_learning_warning(algo: str, timesteps: int, hyperparams: Mapping[str, Any]) -> str | None:
    """A warning when ``timesteps`` (environment steps) <= ``learning_starts``: no gradient step would run.

    None for IPPO: SB3's PPO completes its first rollout and trains on it whatever the budget.
    """
    if check_algo(algo) == "ippo":
        return None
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

    cls = {"iddpg": DDPG, "ippo": PPO, "isac": SAC, "ddpg": DDPG, "td3": TD3, "sac": SAC}[algo]
    data, _saved = read_model_file(path)  # one-line errors for a missing or damaged file
    expected = cls.policy_aliases["MlpPolicy"]
    if not (isinstance(data["policy_class"], type) and issubclass(data["policy_class"], expected)):
        raise TypeError(f"{path} holds a {getattr(data['policy_class'], '__name__', '?')} model, not a "
                        f"{DISPLAY_NAMES[algo]} one ({expected.__name__})")
    return cls.load(path, device=device)


def _noise(std: float, dim: int) -> NormalActionNoise | None:
    if std < 0 or not np.isfinite(std):
        raise ValueError(f"action_noise_sigma must be a finite number >= 0, got {std!r}")
    return NormalActionNoise(np.zeros(dim), np.full(dim, std)) if std > 0 else None


def to_sb3_units(algo: str, config: AeBSConfig, timesteps: int, hyperparams: Mapping[str, Any]) -> tuple[int, dict]:
    """SB3 ``total_timesteps`` and the hyperparameters as SB3 must see them, for ``timesteps`` env steps.

    Only IDDPG, IPPO and ISAC differ: their SB3 counters run in agent slots (one env step is ``n_aebs`` SB3
    timesteps), so the budget is scaled by ``n_aebs``, and IDDPG's and ISAC's ``learning_starts`` and ``buffer_size``
    too, to keep every algorithm on the same environment-step footing (IPPO's ``n_steps`` is per slot, i.e. already
    in env steps of each copy). Experiments and tuning studies both convert through here.

    :param algo: Algorithm name.
    :param config: The environment configuration.
    :param timesteps: Environment steps of training (per env copy).
    :param hyperparams: Hyperparameters in environment-step units (a copy is returned, the input is untouched).
    :return: ``(total_timesteps for one env copy, hyperparameters for build_model)``.
    """
    hp = copy.deepcopy(dict(hyperparams))
    if check_algo(algo) not in PER_AGENT_SLOT_ALGOS:
        return int(timesteps), hp
    m = config.n_aebs
    if algo == "ippo":
        return int(timesteps) * m, hp
    hp["learning_starts"] = int(hp.get("learning_starts", 100)) * m  # 100: SB3's default for DDPG and SAC
    hp["buffer_size"] = int(hp.get("buffer_size", 1_000_000)) * m
    return int(timesteps) * m, hp


def steps_per_env_step(algo: str, config: AeBSConfig) -> int:
    """SB3 timesteps per environment step (``n_aebs`` agent slots for IDDPG, IPPO and ISAC, 1 otherwise)."""
    return config.n_aebs if check_algo(algo) in PER_AGENT_SLOT_ALGOS else 1
