"""The AeBS tuning study: what it optimises (:class:`TuneSettings`, a :class:`tuning.study.StudySettings`), how a
trial is trained and scored on the AeBS env, and :func:`tune`, which runs one through the generic
:func:`tuning.workers.run_study`.

The deployment objective is the configured one (``AeBSConfig.objective``): the deployment EE under the default
``"ee"``, so "deployment EE" below means it; the trial also records the final models' deployment EE, coverage, Jain's
index and median / 5th-percentile rate (user attributes, means over the seeds, and ``seed_per_user``).

- What each trial does (:class:`TuneSettings`): environment steps per seed, evaluation frequency and episodes, seeds.
- Every ``eval_freq`` environment steps the trial evaluates the deployment EE (hover EE of the final layout,
  docs/MODEL.md §9) with deterministic actions on ``eval_episodes`` fixed episodes and reports it for pruning.
- The objective is the mean over the seeds of the deployment EE after training.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import optuna
from stable_baselines3.common.base_class import BaseAlgorithm

from env import AeBSConfig
from experiments.algorithms import build_model, check_algo, resolve_preset, steps_per_env_step, to_sb3_units
from experiments.evaluate import EVAL_LAYOUTS
from sb3_hcmix.serialization import DEFAULT_SEPARATORS, content_hash
from tuning.objective import Objective, TrialEvalCallback, train_and_score
from tuning.spaces import SearchSpace, get_space
from tuning.study import DEFAULT_RUN_DIR, stored_settings
from tuning.workers import run_study

#: Reset seed of the first evaluation episode of every tuning evaluation (kept apart from the training seeds).
EVAL_SEED = 1_000_000


#: AeBSConfig fields added after studies were first stored, with their defaults: left out of a study's stored
#: settings and of the digest in its default name while at the default, so that a study stored (and named) before
#: the field existed is found and stored as before. Resuming does not need the list: :func:`tuning.study.open_study`
#: compares the readable settings, where an absent config field reads as its default.
LATE_CONFIG_FIELDS: dict[str, Any] = {"site_hint": "none", "hint_residual_m": 0.0, "hint_snap_to_ue": False,
                                      "reward_baseline": "none", "hint_restarts": 10}


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """What a study optimises and with which budget (stored in the study; a resumed study must match).

    Attributes:
        algo: one of :data:`experiments.algorithms.ALGOS`.
        config: the environment.
        space: search space name (default: the algorithm's own).
        timesteps: environment steps of training per seed (for IDDPG, SB3 counts ``n_aebs`` agent slots per step;
            the budget is converted so that every algorithm gets the same number of environment steps).
        eval_freq: environment steps between periodic evaluations (pruning points); 0 disables them.
        eval_episodes: evaluation episodes of each evaluation (deterministic actions, fixed reset seeds).
        n_seeds: training seeds per trial (the objective is their mean); the paper's protocol asks for >= 2.
        seed: first training seed (trial seeds are ``seed .. seed + n_seeds - 1``, the same for every trial).
        fixed: hyperparameters pinned for every trial (not sampled), e.g. ``{"learning_rate": 1e-3}``.
        n_envs: parallel env copies per model.
        eval_layouts: UE layouts of the evaluations: ``"training"`` (the config's own, from reset seeds
            :data:`EVAL_SEED` ..) or ``"held-out"`` (layouts the training never saw: ``eval_episodes`` episodes of
            each distribution of :data:`env.evaluation.HELD_OUT_DISTRIBUTIONS`, a fresh layout each, from
            :data:`env.evaluation.HELD_OUT_SEED`; the objective is the mean over all of them).
    """

    algo: str
    config: AeBSConfig = dataclasses.field(default_factory=AeBSConfig)
    space: str | None = None
    timesteps: int = 3000
    eval_freq: int = 1000
    eval_episodes: int = 5
    n_seeds: int = 2
    seed: int = 0
    fixed: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    n_envs: int = 1
    eval_layouts: str = "training"

    def __post_init__(self) -> None:
        check_algo(self.algo)
        if not isinstance(self.config, AeBSConfig):
            raise TypeError(f"config must be an AeBSConfig, got {type(self.config).__name__}")
        if self.eval_layouts not in EVAL_LAYOUTS:
            raise ValueError(f"eval_layouts must be one of {list(EVAL_LAYOUTS)}, got {self.eval_layouts!r}")
        if self.eval_layouts == "held-out":
            from env.evaluation import held_out_config

            held_out_config(self.config, "uniform")  # raises where a model of this config cannot run on them
        for name, minimum in (("timesteps", 1), ("eval_freq", 0), ("eval_episodes", 1), ("n_seeds", 1),
                              ("seed", 0), ("n_envs", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
        space = get_space(self.algo, self.space)  # raises on a bad/incompatible name
        object.__setattr__(self, "space", space.name)
        object.__setattr__(self, "fixed", space.check_fixed(self.fixed))

    #: the objective's name (``study.set_metric_names``; optuna-dashboard shows it)
    metric_name: ClassVar[str] = "deployment_ee_mbit_per_j"
    objective_description: ClassVar[str] = "mean over the training seeds of the deployment EE (Mbit/J), maximised"

    @property
    def search_space(self) -> SearchSpace:
        return get_space(self.algo, self.space)

    # ------------------------------------------------------------------ tuning.study.StudySettings
    def default_study_name(self) -> str:
        return default_study_name(self.algo, self.config)

    def max_resource(self) -> int:
        """Evaluations a trial reports: ``eval_freq`` steps apart on each of its seeds."""
        return self.n_seeds * (self.timesteps // self.eval_freq if self.eval_freq else 0)

    def readable(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """Every setting as it is, the config as the fields that differ from the default (``config_changes``)."""
        default = AeBSConfig().to_dict()
        out = {k: v for k, v in data.items() if k != "config"}
        if isinstance(data.get("config"), Mapping):
            out["config_changes"] = {f: v for f, v in data["config"].items() if default.get(f) != v} or "default"
        return out

    def check(self) -> None:
        check_trial_hyperparams(self)

    def objective(self) -> Objective:
        return settings_objective(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (stored as the study's ``settings`` user attribute)."""
        out = dataclasses.asdict(self)
        out["config"] = stored_config(self.config)
        out["fixed"] = dict(self.fixed)
        if self.eval_layouts == "training":  # the default: absent, so studies stored before it resume
            del out["eval_layouts"]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TuneSettings:
        data = dict(data)
        data["config"] = AeBSConfig.from_dict(data["config"])
        return cls(**data)


def check_trial_hyperparams(settings: TuneSettings) -> None:
    """Build one model from a sampled set with the pinned values, before a study starts or stores its settings.

    Raises:
        ValueError: naming the key and value that do not build (e.g. ``--set bogus=1``).
    """
    from experiments.algorithms import check_hyperparams

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        probe = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))  # in memory, thrown away
    hp = settings.search_space.sample(probe.ask(), settings.fixed, base=resolve_preset(settings.algo))
    check_hyperparams(settings.algo, settings.config, hp, timesteps=settings.timesteps)


# ============================================================================================== evaluation
def deployment_objective(model: BaseAlgorithm, config: AeBSConfig, n_episodes: int, seed: int = EVAL_SEED,
                         eval_layouts: str = "training") -> tuple[float, dict[str, float]]:
    """Mean deployment objective (Mbit/J; ``config.objective``: the deployment EE under ``"ee"``) of ``model`` over
    ``n_episodes`` deterministic episodes reset with ``seed + k``, or (``eval_layouts="held-out"``) over
    ``n_episodes`` held-out episodes of each UE distribution; with the means of the deployment EE and of what the
    users get (``env.qos.PER_USER_METRICS``) over the same episodes."""
    from env.evaluation import (
        HELD_OUT_DISTRIBUTIONS,
        HELD_OUT_SEED,
        evaluate_deployment_policy,
        held_out_config,
    )
    from env.qos import PER_USER_METRICS

    if eval_layouts == "held-out":
        results = [evaluate_deployment_policy(model, held_out_config(config, d), n_episodes=n_episodes,
                                              seed=HELD_OUT_SEED, deterministic=True) for d in HELD_OUT_DISTRIBUTIONS]
    else:
        results = [evaluate_deployment_policy(model, config, n_episodes=n_episodes, seed=seed, deterministic=True)]

    def mean(name: str) -> float:
        return float(np.mean(np.concatenate([getattr(r, name) for r in results])))

    per_user = {"deployment_ee_mbit_per_j": mean("deployment_ee_mbit_per_j"),
                **{k: mean(f"deployment_{k}") for k in PER_USER_METRICS}}
    return mean("deployment_objective_mbit_per_j"), per_user



def train_and_evaluate(
    settings: TuneSettings,
    hyperparams: Mapping[str, Any],
    seed: int,
    trial: optuna.Trial | None = None,
    seed_index: int = 0,
) -> tuple[float, TrialEvalCallback]:
    """Train one model of ``settings.algo`` with ``hyperparams`` and return its final deployment objective
    (:func:`train_and_score` on the AeBS env, evaluated by :func:`deployment_objective`)."""
    algo, cfg = settings.algo, settings.config
    # IDDPG, IPPO and ISAC count agent slots: the budget (and IDDPG's and ISAC's warm-up and buffer) converted as
    # the experiments do
    total_timesteps, sb3_hyperparams = to_sb3_units(algo, cfg, settings.timesteps, hyperparams)
    evals_per_seed = settings.timesteps // settings.eval_freq if settings.eval_freq else 0
    model = build_model(algo, cfg, sb3_hyperparams, seed=seed, n_envs=settings.n_envs, device="cpu")

    def evaluate(trained: BaseAlgorithm) -> tuple[float, dict[str, float]]:
        return deployment_objective(trained, cfg, settings.eval_episodes, eval_layouts=settings.eval_layouts)

    return train_and_score(model, total_timesteps * settings.n_envs, evaluate, eval_freq=settings.eval_freq,
                           steps_per_env_step=settings.n_envs * steps_per_env_step(algo, cfg), trial=trial,
                           step_offset=seed_index * evals_per_seed, seed=seed)



def settings_objective(settings: TuneSettings) -> Objective:
    """The AeBS study's objective: ``settings``' search space over the algorithm's ``default`` preset, then
    :func:`train_and_evaluate` on the seeds ``settings.seed .. settings.seed + n_seeds - 1``."""
    def sample(trial: optuna.Trial) -> dict[str, Any]:
        return settings.search_space.sample(trial, settings.fixed, base=resolve_preset(settings.algo))

    def run(hp: dict[str, Any], seed: int, trial: optuna.Trial, seed_index: int) -> tuple[float, TrialEvalCallback]:
        return train_and_evaluate(settings, hp, seed, trial=trial, seed_index=seed_index)

    return Objective(sample, run, range(settings.seed, settings.seed + settings.n_seeds))



# ============================================================================================== names
def stored_config(config: AeBSConfig) -> dict[str, Any]:
    """``config`` as a study stores it (and its default name hashes it): every field but the
    :data:`LATE_CONFIG_FIELDS` at their defaults."""
    return {k: v for k, v in config.to_dict().items() if not (k in LATE_CONFIG_FIELDS and v == LATE_CONFIG_FIELDS[k])}


def _config_digest(config: AeBSConfig) -> str:
    # json's default separators: the names of studies created by earlier versions must not change
    return content_hash(stored_config(config), 8, separators=DEFAULT_SEPARATORS)


def config_summary(config: AeBSConfig, max_len: int = 48) -> str:
    """The fields that differ from ``AeBSConfig()``, short: ``n_aebs3-n_ues20-max_steps10`` ('' for the default)."""
    default = AeBSConfig().to_dict()
    parts = []
    for field, value in config.to_dict().items():
        if default.get(field) != value:
            text = f"{value:g}" if isinstance(value, float) else str(value)
            parts.append(f"{field}{text}")
    out = "-".join(parts)
    out = "".join(c if c.isalnum() or c in "._-" else "_" for c in out)
    return out if len(out) <= max_len else out[: max_len - 1].rstrip("-_") + "~"


def default_study_name(algo: str, config: AeBSConfig) -> str:
    """``<algo>-default`` for the default config, else ``<algo>-<summary of the changed fields>-<8 hex>``.

    The hash (of the whole config) keeps names unique when the summary is cut.
    """
    if config == AeBSConfig():
        return f"{algo}-default"
    return f"{algo}-{config_summary(config)}-{_config_digest(config)}"



def settings_of(study: optuna.Study) -> TuneSettings:
    """The :class:`TuneSettings` an AeBS study was created with."""
    return TuneSettings.from_dict(stored_settings(study))


# ============================================================================================== running
def tune(
    algo: str,
    config: AeBSConfig | None = None,
    *,
    space: str | None = None,
    timesteps: int = 3000,
    eval_freq: int = 1000,
    eval_episodes: int = 5,
    n_seeds: int = 2,
    seed: int = 0,
    fixed: Mapping[str, Any] | None = None,
    n_envs: int = 1,
    eval_layouts: str = "training",
    run_dir: str | os.PathLike[str] = DEFAULT_RUN_DIR,
    **study_options: Any,
) -> optuna.Study:
    """Tune ``algo`` on ``config`` (default ``AeBSConfig()``): run trials until the study has ``n_trials`` finished.

    ``space``, ``timesteps``, ``eval_freq``, ``eval_episodes``, ``n_seeds``, ``seed``, ``fixed``, ``n_envs`` and
    ``eval_layouts`` are what each trial does (:class:`TuneSettings`); everything else (``n_trials``, ``n_new_trials``,
    ``workers``, ``storage``, ``study_name``, ``pruner``, ``sampler`` ...) is :func:`tuning.workers.run_study`'s.

    Raises:
        ValueError: for invalid arguments (algorithm, budget, search space, storage, settings of an existing study).
    """
    settings = TuneSettings(
        algo=algo, config=AeBSConfig() if config is None else config, space=space, timesteps=timesteps,
        eval_freq=eval_freq, eval_episodes=eval_episodes, n_seeds=n_seeds, seed=seed, fixed=dict(fixed or {}),
        n_envs=n_envs, eval_layouts=eval_layouts,
    )
    return run_study(settings, run_dir=run_dir, **study_options)
