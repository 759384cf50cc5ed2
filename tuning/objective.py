"""The objective of a tuning trial: train on ``n_seeds`` seeds, report the periodic deployment objective, return
the mean. The deployment objective is the configured one (``AeBSConfig.objective``): the deployment EE under the
default ``"ee"``, so "deployment EE" below means it; the trial also records the final models' deployment EE,
coverage, Jain's index and median / 5th-percentile rate (user attributes, means over the seeds, and
``seed_per_user``).

- Budget knobs (:class:`TuneSettings`): environment steps per seed, evaluation frequency and episodes, seeds.
- Every ``eval_freq`` environment steps :class:`TrialEvalCallback` evaluates the deployment EE (hover EE of the
  final layout, docs/MODEL.md §9) with deterministic actions on ``eval_episodes`` fixed episodes and reports it to the
  trial (step = ``seed_index * evals_per_seed + k``, so every trial reports the same steps) for median pruning.
- The objective is the mean over the seeds of the deployment EE after training.
- Divergence (a non-finite loss in SB3's logger, non-finite network parameters, a non-finite EE) raises
  :class:`TrialDiverged`; the study records the trial as FAIL with ``user_attrs["fail_reason"]`` and goes on.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from env import AeBSConfig
from sb3_hcmix.algorithms import build_model, check_algo, resolve_preset, sb3_budget, steps_per_env_step
from sb3_hcmix.serialization import to_jsonable
from tuning.spaces import get_space

#: Reset seed of the first evaluation episode of every tuning evaluation (kept apart from the training seeds).
EVAL_SEED = 1_000_000
#: What ``TuneSettings.eval_layouts`` accepts.
EVAL_LAYOUTS = ("training", "held-out")
#: Logger keys watched for divergence.
LOSS_KEYS = ("train/critic_loss", "train/actor_loss", "train/ent_coef_loss", "train/ent_coef", "train/loss",
             "train/value_loss")


class TrialDiverged(Exception):
    """Training produced non-finite numbers (loss, parameters, EE): the trial fails, the study goes on."""


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """What a study optimises and with which budget (stored in the study; a resumed study must match).

    Attributes:
        algo: one of :data:`sb3_hcmix.algorithms.ALGOS`.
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

    @property
    def search_space(self):
        return get_space(self.algo, self.space)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (stored as the study's ``settings`` user attribute)."""
        out = dataclasses.asdict(self)
        out["config"] = self.config.to_dict()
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
    from sb3_hcmix.algorithms import check_hyperparams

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


def _nonfinite_parameters(model: BaseAlgorithm) -> str | None:
    for name, param in model.policy.named_parameters():
        if not bool(th.isfinite(param).all()):
            return name
    return None


#: What a trial's evaluation returns: the objective, or the objective and named values recorded beside it.
Evaluation = Callable[[BaseAlgorithm], "float | tuple[float, Mapping[str, float]]"]


class TrialEvalCallback(BaseCallback):
    """Watch for divergence every step; every ``eval_freq`` env steps evaluate the model and report it to the trial.

    Args:
        trial: the Optuna trial (``None``: evaluate and record only).
        evaluate: ``evaluate(model)`` -> the objective (higher is better), or ``(objective, {name: value})``; the
            named values of the last evaluation are kept in :attr:`per_user` (the AeBS objective's per-user metrics).
        eval_freq: environment steps between evaluations (0: none).
        steps_per_env_step: SB3 timesteps per environment step (``n_envs``, times ``n_aebs`` for IDDPG and IPPO;
            1 to count in SB3's timesteps).
        step_offset: added to the evaluation index in ``trial.report`` (``seed_index * evals_per_seed``).
    """

    def __init__(
        self,
        trial: optuna.Trial | None,
        evaluate: Evaluation,
        eval_freq: int,
        steps_per_env_step: int = 1,
        step_offset: int = 0,
    ) -> None:
        super().__init__(verbose=0)
        self.trial = trial
        self.evaluate_model = evaluate
        self.eval_freq = int(eval_freq)
        self.steps_per_env_step = int(steps_per_env_step)
        self.step_offset = int(step_offset)
        self.evaluations: list[tuple[int, float]] = []  # (env steps, objective)
        self.per_user: dict[str, float] = {}  # of the last evaluation: the named values evaluate returned
        self.pruned = False
        self._next_eval = self.eval_freq

    def env_steps(self) -> int:
        return self.num_timesteps // self.steps_per_env_step

    def _check_losses(self) -> None:
        values = self.model.logger.name_to_value
        for key in LOSS_KEYS:
            if key in values and not math.isfinite(float(values[key])):
                raise TrialDiverged(f"non-finite {key} ({values[key]}) after {self.env_steps()} env steps")

    def evaluate(self) -> float:
        bad = _nonfinite_parameters(self.model)
        if bad is not None:
            raise TrialDiverged(f"non-finite network parameter {bad!r} after {self.env_steps()} env steps")
        result = self.evaluate_model(self.model)
        value, named = result if isinstance(result, tuple) else (result, {})
        if isinstance(result, tuple) and (len(result) != 2 or not isinstance(named, Mapping)):
            raise TypeError(f"evaluate(model) must return a number or (number, {{name: value}}), got {result!r} "
                            "(SB3's evaluate_policy returns (mean, std): pass evaluate_policy(...)[0])")
        value, self.per_user = float(value), dict(named)
        if not math.isfinite(value):
            raise TrialDiverged(f"non-finite objective ({value}) after {self.env_steps()} env steps")
        self.evaluations.append((self.env_steps(), value))
        return value

    def _on_step(self) -> bool:
        self._check_losses()
        if self.eval_freq <= 0 or self.env_steps() < self._next_eval:
            return True
        self._next_eval += self.eval_freq
        value = self.evaluate()
        if self.trial is not None:
            self.trial.report(value, self.step_offset + len(self.evaluations) - 1)
            if self.trial.should_prune():
                self.pruned = True
                return False
        return True


# ============================================================================================== training
def train_and_score(
    model: BaseAlgorithm,
    total_timesteps: int,
    evaluate: Evaluation,
    *,
    eval_freq: int = 0,
    steps_per_env_step: int = 1,
    trial: optuna.Trial | None = None,
    step_offset: int = 0,
    seed: int | None = None,
) -> tuple[float, TrialEvalCallback]:
    """Train ``model`` for ``total_timesteps`` (SB3's units) with periodic evaluations, and return its final score.

    The core of every trial, for any SB3 or sb3_hcmix model and any evaluation: ``callback.model`` is the trained
    model, ``callback.evaluations`` the (env steps, objective) curve.

    Raises:
        TrialDiverged: on non-finite losses, parameters or objective.
        optuna.TrialPruned: when the pruner stops the trial at a periodic evaluation.
    """
    callback = TrialEvalCallback(trial, evaluate, eval_freq, steps_per_env_step, step_offset)
    try:
        model.learn(total_timesteps, callback=callback)
    except TrialDiverged:
        raise
    except (ValueError, RuntimeError, FloatingPointError) as exc:
        # NaN weights produce NaN actions, which the env or torch reject: report that as divergence
        bad = _nonfinite_parameters(model)
        if bad is not None:
            raise TrialDiverged(f"non-finite network parameter {bad!r} ({type(exc).__name__}: {exc})") from exc
        raise
    if callback.pruned:
        raise optuna.TrialPruned(f"pruned at env step {callback.env_steps()} (seed {seed})")
    callback.model = model
    if callback.evaluations and callback.evaluations[-1][0] == callback.env_steps():
        final = callback.evaluations[-1][1]  # the last periodic evaluation was at the end of training
    else:
        final = callback.evaluate()
    return final, callback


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
    # IDDPG and IPPO count agent slots: the budget (and IDDPG's warm-up and buffer) converted as the experiments do
    total_timesteps, sb3_hyperparams = sb3_budget(algo, cfg, settings.timesteps, hyperparams)
    evals_per_seed = settings.timesteps // settings.eval_freq if settings.eval_freq else 0
    model = build_model(algo, cfg, sb3_hyperparams, seed=seed, n_envs=settings.n_envs, device="cpu")

    def evaluate(trained: BaseAlgorithm) -> tuple[float, dict[str, float]]:
        return deployment_objective(trained, cfg, settings.eval_episodes, eval_layouts=settings.eval_layouts)

    return train_and_score(model, total_timesteps * settings.n_envs, evaluate, eval_freq=settings.eval_freq,
                           steps_per_env_step=settings.n_envs * steps_per_env_step(algo, cfg), trial=trial,
                           step_offset=seed_index * evals_per_seed, seed=seed)


class Objective:
    """``objective(trial)``: sample hyperparameters, train one model per seed, return the mean final objective.

    Generic: ``sample(trial)`` returns the trial's hyperparameters and ``run(hyperparams, seed, trial, seed_index)``
    trains and scores one model (:func:`train_and_score`); :func:`settings_objective` is the AeBS one. Records on the
    trial: ``hyperparams`` (the whole preset, ``policy_kwargs`` included), the derived ``utd_ratio``
    (``gradient_steps / train_freq``) and ``net_arch``, ``seed_values``, ``seed_per_user`` (the named values of each
    seed's final evaluation) and their means, ``evaluations``, ``train_time_s``; on divergence ``fail_reason`` and
    ``diverged`` before raising :class:`TrialDiverged`.
    """

    def __init__(
        self,
        sample: Callable[[optuna.Trial], dict[str, Any]],
        run: Callable[[dict[str, Any], int, optuna.Trial, int], tuple[float, TrialEvalCallback]],
        seeds: Sequence[int],
    ) -> None:
        self.sample, self.run, self.seeds = sample, run, list(seeds)
        if not self.seeds:
            raise ValueError("seeds must hold at least one training seed")

    def __call__(self, trial: optuna.Trial) -> float:
        hp = self.sample(trial)
        trial.set_user_attr("hyperparams", to_jsonable(hp))
        for name, value in _derived(hp).items():  # what earlier versions sampled, now a consequence of the keywords
            trial.set_user_attr(name, value)
        start = time.perf_counter()
        values: list[float] = []
        per_user: list[dict[str, float]] = []
        curves: list[list[list[float]]] = []
        try:
            for i, seed in enumerate(self.seeds):
                value, callback = self.run(hp, seed, trial, i)
                values.append(value)
                per_user.append(callback.per_user)
                curves.append([[float(t), float(v)] for t, v in callback.evaluations])
                trial.set_user_attr("seed_values", values)
                trial.set_user_attr("seed_per_user", per_user)
        except TrialDiverged as exc:
            trial.set_user_attr("fail_reason", f"diverged: {exc}")
            trial.set_user_attr("diverged", True)
            trial.set_user_attr("train_time_s", time.perf_counter() - start)
            raise
        except KeyboardInterrupt:
            trial.set_user_attr("fail_reason", "interrupted: KeyboardInterrupt")
            trial.set_user_attr("interrupted", True)
            raise
        finally:
            trial.set_user_attr("evaluations", curves)
        trial.set_user_attr("train_time_s", time.perf_counter() - start)
        for name in per_user[0]:  # what the final models give the users, mean over seeds
            trial.set_user_attr(name, float(np.mean([p[name] for p in per_user])))
        return float(np.mean(values))


def settings_objective(settings: TuneSettings) -> Objective:
    """The AeBS study's objective: ``settings``' search space over the algorithm's ``default`` preset, then
    :func:`train_and_evaluate` on the seeds ``settings.seed .. settings.seed + n_seeds - 1``."""
    def sample(trial: optuna.Trial) -> dict[str, Any]:
        return settings.search_space.sample(trial, settings.fixed, base=resolve_preset(settings.algo))

    def run(hp: dict[str, Any], seed: int, trial: optuna.Trial, seed_index: int) -> tuple[float, TrialEvalCallback]:
        return train_and_evaluate(settings, hp, seed, trial=trial, seed_index=seed_index)

    return Objective(sample, run, range(settings.seed, settings.seed + settings.n_seeds))


def _derived(hp: Mapping[str, Any]) -> dict[str, Any]:
    """Quantities derived from a preset that earlier versions sampled: ``utd_ratio`` and ``net_arch``."""
    out: dict[str, Any] = {}
    freq, steps = hp.get("train_freq", 1), hp.get("gradient_steps", 1)
    if isinstance(freq, int) and isinstance(steps, int) and freq > 0 and steps > 0:
        out["utd_ratio"] = steps / freq
    net_arch = (hp.get("policy_kwargs") or {}).get("net_arch")
    if net_arch is not None:
        out["net_arch"] = to_jsonable(net_arch)
    return out
