"""Run budgets of ``compare`` and ``reproduce``: how much to train, on how many seeds, with which references.

A budget is not a preset: a preset is the hyperparameters of an algorithm (:mod:`sb3_hcmix.presets`,
``--hyperparams``); a budget says how long and how often to run them (``--budget``).

- ``quick``: a small budget that shows the ordering the algorithms reach on the paper's default configuration;
  ``compare --budget quick`` is sized to finish within 10 minutes on 2 cores with ``--workers 2``.
- ``paper``: the paper's sizes (M = 10 AeBSs, 100 UEs, urban; the sweeps of Figs. 3–7), 5 seeds, the full reference
  budget of docs/MODEL.md §5. ``compare`` trains 100,000 steps on 16 copies with the ``long`` preset (the tuned
  keywords with a decaying rate), where the mixing learners' curves flatten (docs/RESULTS.md, "Long runs");
  ``reproduce`` 30,000 steps on one copy per point of the figures' sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from env import AeBSConfig
from experiments.algorithms import PAPER_ALGOS
from experiments.specs import EvalSettings, ReferenceSettings


@dataclass(frozen=True)
class Budget:
    """A named run budget: environment, training length, seeds, evaluation and reference settings.

    Attributes:
        name: ``"quick"`` or ``"paper"``.
        description: one line for ``--help``.
        config: AeBSConfig overrides of the base configuration (empty: the paper's defaults).
        timesteps: environment steps per training run.
        seeds: training seeds per (algorithm, setting) for ``compare``.
        reproduce_seeds: seeds per (algorithm, setting) for ``reproduce``.
        reproduce_timesteps: environment steps per run for ``reproduce`` (its sweeps have many settings).
        eval: evaluation settings.
        references: reference-layout budget.
        compare_algos: default algorithms of ``compare``.
        n_envs: env copies each ``compare`` run trains on, stepped in one batched simulation; ``timesteps`` counts
            the steps of all copies, and with one gradient step per batched step a run makes one update per
            ``n_envs`` env steps (docs/RESULTS.md measures what that costs and buys).
        compare_preset: the preset ``compare`` uses when ``--hyperparams`` is not given (``reproduce`` uses
            ``default``).
    """

    name: str
    description: str
    config: dict[str, Any]
    timesteps: int
    seeds: int
    reproduce_seeds: int
    reproduce_timesteps: int
    eval: EvalSettings
    references: ReferenceSettings
    compare_algos: tuple[str, ...] = PAPER_ALGOS + ("ddpg",)
    n_envs: int = 1
    compare_preset: str = "default"


BUDGETS: dict[str, Budget] = {
    "quick": Budget(
        name="quick",
        description="small budget: compare ~10 min on 2 cores with --workers 2 (20000 steps/run on 4 copies, "
                    "3 seeds); reproduce all ~35 min",
        config={},
        timesteps=20_000,
        n_envs=4,
        seeds=3,
        reproduce_seeds=1,
        reproduce_timesteps=3_000,
        eval=EvalSettings(n_episodes=10, curve_every=2_000, curve_episodes=5),
        references=ReferenceSettings(n_random_layouts=200, optimizer_starts=1),
    ),
    "paper": Budget(
        name="paper",
        description="the paper's sizes (M=10, 100 UEs, urban; Figs. 3-7 sweeps), 5 seeds: compare 100k steps/run "
                    "on 16 copies with the long preset, ~80 min on 2 cores with --workers 2; reproduce 30k "
                    "steps/run, all ~50 CPU-hours (spread it over machines)",
        config={},
        timesteps=100_000,
        n_envs=16,
        compare_preset="long",
        seeds=5,
        reproduce_seeds=5,
        reproduce_timesteps=30_000,
        eval=EvalSettings(n_episodes=10, curve_every=5_000, curve_episodes=5),
        references=ReferenceSettings(n_random_layouts=500, optimizer_starts=8),
    ),
}


def get_budget(name: str) -> Budget:
    """The budget called ``name`` (``ValueError`` naming the choices otherwise)."""
    if name not in BUDGETS:
        raise ValueError(f"budget must be one of {sorted(BUDGETS)}, got {name!r}")
    return BUDGETS[name]


def describe_budget(budget: Budget) -> str:
    """One sentence for ``--help``."""
    ev, rf = budget.eval, budget.references
    cfg = AeBSConfig.from_dict(budget.config)
    return (
        f"{budget.name} = {cfg.n_aebs} AeBSs, {cfg.n_ues} UEs, {cfg.scenario}; compare {budget.timesteps} steps"
        f"{f' on {budget.n_envs} copies' if budget.n_envs > 1 else ''} x {budget.seeds} seeds, reproduce {budget.reproduce_timesteps} steps x {budget.reproduce_seeds} seed(s); "
        f"{ev.n_episodes} eval episodes; optimizer {rf.optimizer_starts} start(s) "
        f"({budget.description})"
    )
