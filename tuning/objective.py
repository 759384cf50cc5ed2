"""The core of a tuning trial, for any SB3 or sb3_hcmix model and any evaluation: train, evaluate periodically,
report to the trial, and return the mean score over the trial's seeds.

- :func:`train_and_score` trains one model with a :class:`TrialEvalCallback`: every ``eval_freq`` environment steps
  it calls ``evaluate(model)`` and reports the score to the trial (step = ``seed_index * evals_per_seed + k``, so
  every trial reports the same steps) for pruning.
- :class:`Objective` samples a trial's hyperparameters, runs one model per seed and returns the mean final score;
  what an evaluation returns beside its score (the AeBS objective's per-user metrics) is recorded on the trial.
- Divergence (a non-finite loss in SB3's logger, non-finite network parameters, a non-finite score) raises
  :class:`TrialDiverged`; the study records the trial as FAIL with ``user_attrs["fail_reason"]`` and goes on.

What is trained and how it is scored comes from the caller: :func:`tuning.generic.optimize` for a model and env of
your own, ``experiments.study`` for the AeBS deployment studies.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hcmix.serialization import to_jsonable

#: Logger keys watched for divergence.
LOSS_KEYS = ("train/critic_loss", "train/actor_loss", "train/ent_coef_loss", "train/ent_coef", "train/loss",
             "train/value_loss")


class TrialDiverged(Exception):
    """Training produced non-finite numbers (loss, parameters, score): the trial fails, the study goes on."""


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
        steps_per_env_step: SB3 timesteps per environment step (``n_envs``, times ``n_aebs`` for IDDPG, IPPO and ISAC;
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


class Objective:
    """``objective(trial)``: sample hyperparameters, train one model per seed, return the mean final objective.

    Generic: ``sample(trial)`` returns the trial's hyperparameters and ``run(hyperparams, seed, trial, seed_index)``
    trains and scores one model (:func:`train_and_score`); ``TuneSettings.objective()`` is the AeBS one. Records on the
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
