"""Tune any SB3 or sb3_hcmix model on any environment: you give a model factory and an evaluation, as
rl-baselines3-zoo's ``hyperparams_opt`` takes a sampler and an env.

::

    from mpe2 import simple_spread_v4
    from stable_baselines3.common.evaluation import evaluate_policy
    from sb3_hcmix import VDNDDPG, get_preset
    from sb3_hcmix.wrappers import ParallelJointEnv
    from tuning.generic import optimize
    from tuning.spaces import SEARCH_SPACES

    make_env = lambda: ParallelJointEnv(simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25))
    study = optimize(lambda hp, seed: VDNDDPG("MlpPolicy", make_env(), seed=seed, **hp),
                     lambda model: evaluate_policy(model, make_env(), n_eval_episodes=10)[0],
                     SEARCH_SPACES["vdn"], base=get_preset("mpe"), timesteps=50_000, n_trials=20)
    model = VDNDDPG("MlpPolicy", make_env(), **study.best_trial.user_attrs["hyperparams"])

Every trial runs through the same core as the AeBS studies (:func:`tuning.objective.train_and_score`): divergence
(non-finite losses, parameters or objective) fails the trial and the study goes on, periodic evaluations every
``eval_freq`` timesteps feed the pruner, and the trial records the whole set of hyperparameters
(``user_attrs["hyperparams"]``, ``policy_kwargs`` included), each seed's value and the evaluation curves.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import optuna
from stable_baselines3.common.base_class import BaseAlgorithm

from tuning.objective import Evaluation, Objective, TrialDiverged, TrialEvalCallback, train_and_score
from tuning.spaces import Param, SearchSpace
from tuning.storage import resolve_storage
from tuning.study import PRUNERS, make_pruner, make_sampler


def optimize(
    make_model: Callable[[dict[str, Any], int], BaseAlgorithm],
    evaluate: Evaluation,
    space: SearchSpace | Sequence[Param],
    *,
    timesteps: int,
    n_trials: int,
    base: Mapping[str, Any] | None = None,
    fixed: Mapping[str, Any] | None = None,
    seeds: Sequence[int] = (0,),
    eval_freq: int = 0,
    study_name: str = "study",
    storage: str | os.PathLike[str] | None = None,
    sampler_seed: int | None = None,
    pruner: str = "median",
) -> optuna.Study:
    """Run ``n_trials`` trials; return the study (``study.best_trial.user_attrs["hyperparams"]`` is the best set).

    Args:
        make_model: ``make_model(hyperparams, seed)`` -> an untrained model (the env built inside).
        evaluate: ``evaluate(model)`` -> the objective to maximise, or ``(objective, {name: value})``.
        space: the search space (e.g. ``tuning.spaces.SEARCH_SPACES["vdn"]``) or a list of
            :class:`~tuning.spaces.Param`.
        timesteps: ``model.learn``'s ``total_timesteps`` per seed (SB3's units: every slot of a VecEnv counts).
        n_trials: trials to run in this call (a study loaded from ``storage`` keeps its earlier ones).
        base: the hyperparameters the sampled ones are laid over (e.g. ``get_preset("mpe")``).
        fixed: hyperparameters pinned for every trial (not sampled).
        seeds: training seeds of each trial; the objective is the mean of their final values.
        eval_freq: timesteps between periodic evaluations, the pruner's steps (0: none, only the final one).
        study_name: the study's name in ``storage``.
        storage: ``None`` for a study in memory, a journal / SQLite path or a database URL
            (:func:`tuning.storage.resolve_storage`); a study of that name there is resumed.
        sampler_seed: seed of the TPE sampler (reproducible trials in one process).
        pruner: ``"median"``, ``"halving"``, ``"hyperband"`` or ``"none"``.

    Raises:
        ValueError / TypeError: on a bad argument, naming it.
    """
    if not callable(make_model) or not callable(evaluate):
        raise TypeError("make_model and evaluate must be callables: make_model(hyperparams, seed) -> model, "
                        "evaluate(model) -> float")
    params = tuple(space.params) if isinstance(space, SearchSpace) else tuple(space)
    if not params or not all(isinstance(p, Param) for p in params):
        raise TypeError(f"space must be a SearchSpace or a non-empty sequence of Param, got {space!r}")
    search = space if isinstance(space, SearchSpace) else SearchSpace("custom", params, ())
    for name, value, minimum in (("timesteps", timesteps, 1), ("n_trials", n_trials, 1), ("eval_freq", eval_freq, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    seeds = [int(s) for s in seeds]
    if pruner not in PRUNERS:
        raise ValueError(f"pruner must be one of {list(PRUNERS)}, got {pruner!r}")
    evals_per_seed = timesteps // eval_freq if eval_freq else 0
    resolved = None if storage is None else resolve_storage(storage, os.fspath(storage))
    study = optuna.create_study(
        study_name=study_name, storage=resolved, direction="maximize", load_if_exists=True,
        sampler=make_sampler("tpe", sampler_seed),
        pruner=make_pruner(pruner, len(seeds) * evals_per_seed),
    )
    base = dict(base or {})

    def sample(trial: optuna.Trial) -> dict[str, Any]:
        return search.sample(trial, fixed, base=base)

    def run(hp: dict[str, Any], seed: int, trial: optuna.Trial, seed_index: int) -> tuple[float, TrialEvalCallback]:
        return train_and_score(make_model(dict(hp), seed), timesteps, evaluate, eval_freq=eval_freq, trial=trial,
                               step_offset=seed_index * evals_per_seed, seed=seed)

    study.optimize(Objective(sample, run, seeds), n_trials=n_trials, catch=(TrialDiverged,))
    return study
