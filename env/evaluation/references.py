"""The references of every evaluation episode (random / k-means / optimized layouts, the energy-aware heuristic
flying to the k-means and optimized sites) and the scores against them (fraction of optimized, normalised
score). See :mod:`env.evaluation`.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from env import AeBSConfig, MultiAeBSParallelEnv
from env import references as refs
from env.evaluation.episodes import (
    EvaluationResult,
    _check_episodes,
    energy_aware_policy,
    evaluate_deployment_policy,
)
from env.evaluation.statistics import MetricSummary, mean_confidence_interval
from env.physics import evaluate_deployment


# ============================================================================================== references
@dataclass(frozen=True)
class ReferenceScores:
    """Reference EEs (Mbit/J, hover) on the UE layout and transmit powers of each evaluation episode (§5, §9)."""

    config: AeBSConfig
    seeds: np.ndarray  #: (n,) reset seeds of the evaluation episodes the references belong to
    random_ee_mbit_per_j: np.ndarray  #: (n,) mean EE of ``n_random_layouts`` random layouts
    kmeans_ee_mbit_per_j: np.ndarray  #: (n,)
    optimized_ee_mbit_per_j: np.ndarray  #: (n,) NaN when the optimizer was skipped
    kmeans_layouts: np.ndarray  #: (n, M, 2) m
    optimized_layouts: np.ndarray  #: (n, M, 2) m (NaN when skipped)
    n_random_layouts: int
    optimizer_budget: int | None
    optimizer_time_limit_s: float | None
    optimizer_timed_out: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  #: (n,)
    #: (n,) energy-aware heuristic flying to the k-means sites (:func:`energy_aware_policy`): mean per-step EE of
    #: the episode, flight power included (as ``EvaluationResult.episode_ee_mbit_per_j``) ...
    heuristic_kmeans_episode_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) ... and the hover EE of where it ended (as ``EvaluationResult.deployment_ee_mbit_per_j``)
    heuristic_kmeans_deployment_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) the same heuristic flying to the optimized sites; NaN when the optimizer was skipped
    heuristic_optimized_episode_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heuristic_optimized_deployment_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) wall time of computing the k-means / optimized layout of each episode (its first computation in this
    #: process: the cache returns it afterwards), s; what a learned policy's ``inference_wall_s`` replaces
    kmeans_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    optimizer_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        return {
            name: mean_confidence_interval(getattr(self, name), confidence)
            for name in ("random_ee_mbit_per_j", "kmeans_ee_mbit_per_j", "optimized_ee_mbit_per_j",
                         "heuristic_kmeans_episode_ee_mbit_per_j", "heuristic_kmeans_deployment_ee_mbit_per_j",
                         "heuristic_optimized_episode_ee_mbit_per_j", "heuristic_optimized_deployment_ee_mbit_per_j")
        }


#: Salt of the references' RNG streams, so they never coincide with the env's stream of the same seed.
_REFERENCE_SALT = 0x5E9_2023


def _episode_state(config: AeBSConfig, episode_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """UE positions and transmit powers of the episode reset with ``episode_seed`` (what the policies face)."""
    env = MultiAeBSParallelEnv(config)
    env.reset(seed=episode_seed)
    return env.ue_xy.copy(), env.tx_power_w.copy()


@functools.lru_cache(maxsize=4096)
def _episode_references(
    config: AeBSConfig,
    episode_seed: int,
    n_random_layouts: int,
    optimizer_budget: int | None,
    optimizer_time_limit_s: float | None,
) -> tuple[float, float, float, np.ndarray, np.ndarray, bool, float, float, float, float, float, float]:
    """(random EE, k-means EE, optimized EE in bit/J, k-means layout, optimized layout, timed out, then the
    heuristic's episode EE and deployment EE in Mbit/J to the k-means sites, then to the optimized sites, then the
    wall time of computing the k-means and the optimized layout in s (NaN when skipped)) of one episode.

    Cached per argument tuple (``AeBSConfig`` is frozen, hence hashable): the optimizer costs seconds per episode.
    The three references draw from independent streams, so changing the optimizer budget leaves the random and
    k-means numbers unchanged. The heuristic is deterministic (no stream): it flies the episode itself, through
    :func:`evaluate_deployment_policy` with the episode's seed, as the learners are scored.
    """
    ue_xy, tx_power_w = _episode_state(config, episode_seed)
    rng_random, rng_kmeans, rng_opt = (
        np.random.default_rng(s) for s in np.random.SeedSequence([_REFERENCE_SALT, episode_seed]).spawn(3)
    )
    random_ee = refs.mean_random_ee(ue_xy, tx_power_w, config, rng_random, n_layouts=n_random_layouts)
    t0 = time.perf_counter()
    kmeans_xy = refs.kmeans_layout(ue_xy, config, rng_kmeans)
    kmeans_s = time.perf_counter() - t0
    kmeans_ee = float(evaluate_deployment(kmeans_xy, ue_xy, tx_power_w, config).energy_efficiency)
    if optimizer_budget is None:
        opt_xy, opt_ee, timed_out, optimizer_s = np.full_like(kmeans_xy, np.nan), math.nan, False, math.nan
    else:
        t0 = time.perf_counter()
        res = refs.optimize_layout(
            ue_xy, tx_power_w, config, rng_opt, budget=optimizer_budget, time_limit_s=optimizer_time_limit_s
        )
        optimizer_s = time.perf_counter() - t0
        opt_xy, opt_ee, timed_out = res.layout, float(res.energy_efficiency), bool(res.timed_out)
    heuristic_kmeans = _heuristic_episode(config, episode_seed, kmeans_xy)
    heuristic_opt = (math.nan, math.nan) if optimizer_budget is None else _heuristic_episode(config, episode_seed, opt_xy)
    for arr in (kmeans_xy, opt_xy):
        arr.setflags(write=False)  # cached: callers must not mutate
    return ((float(random_ee), kmeans_ee, opt_ee, kmeans_xy, opt_xy, timed_out) + heuristic_kmeans + heuristic_opt
            + (kmeans_s, optimizer_s))


def _heuristic_episode(config: AeBSConfig, episode_seed: int, sites_xy: np.ndarray) -> tuple[float, float]:
    """(episode EE, deployment EE) in Mbit/J of :func:`energy_aware_policy` to ``sites_xy`` in one episode."""
    result = evaluate_deployment_policy(energy_aware_policy(sites_xy), config, n_episodes=1, seed=episode_seed)
    return float(result.episode_ee_mbit_per_j[0]), float(result.deployment_ee_mbit_per_j[0])


def reference_scores(
    config: AeBSConfig,
    seed: int = 0,
    n_episodes: int = 10,
    *,
    n_random_layouts: int = 500,
    optimizer_budget: int | None = 8,
    optimizer_time_limit_s: float | None = refs.OPTIMIZER_TIME_LIMIT_S,
) -> ReferenceScores:
    """Random / k-means / optimized reference EEs for the evaluation episodes ``seed .. seed + n_episodes - 1``.

    Each episode's references use that episode's UE layout and transmit powers (drawn at reset), i.e. exactly the
    scenario an algorithm faced in :func:`evaluate_deployment_policy` with the same ``config``, ``seed`` and
    ``n_episodes``. Results are cached per (config, episode seed, settings) for the life of the process.

    Args:
        config: the scenario.
        seed: reset seed of the first evaluation episode.
        n_episodes: number of evaluation episodes.
        n_random_layouts: random layouts averaged for the random reference (docs/MODEL.md §5: 500).
        optimizer_budget: starts of :func:`env.references.optimize_layout` (spec: 8, ~10 s per episode at M = 10);
            ``None`` skips the optimizer (optimized EE = NaN).
        optimizer_time_limit_s: wall-clock safety net of one optimizer run (None: none). The optimizer's budget is
            work (starts), so its result depends only on the seed; a net that binds makes the optimized EE depend
            on machine load, and ``optimizer_timed_out`` says when it did.

    Returns:
        :class:`ReferenceScores` (EE in Mbit/J), with the episode and deployment EE of the energy-aware heuristic
        flying each episode to its k-means and optimized sites (NaN for the optimized ones when skipped).
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    n_episodes, seed = _check_episodes(n_episodes, seed)
    if isinstance(n_random_layouts, bool) or not isinstance(n_random_layouts, (int, np.integer)) or n_random_layouts < 1:
        raise ValueError(f"n_random_layouts must be an int >= 1, got {n_random_layouts!r}")
    if optimizer_budget is not None and (
        isinstance(optimizer_budget, bool) or not isinstance(optimizer_budget, (int, np.integer)) or optimizer_budget < 1
    ):
        raise ValueError(f"optimizer_budget must be an int >= 1 or None, got {optimizer_budget!r}")
    budget = None if optimizer_budget is None else int(optimizer_budget)
    limit = None if optimizer_time_limit_s is None else float(optimizer_time_limit_s)
    rows = [_episode_references(config, s, int(n_random_layouts), budget, limit) for s in range(seed, seed + n_episodes)]
    to_mbit = 1e-6
    return ReferenceScores(
        config=config,
        seeds=np.arange(seed, seed + n_episodes),
        random_ee_mbit_per_j=np.array([r[0] for r in rows]) * to_mbit,
        kmeans_ee_mbit_per_j=np.array([r[1] for r in rows]) * to_mbit,
        optimized_ee_mbit_per_j=np.array([r[2] for r in rows]) * to_mbit,
        kmeans_layouts=np.stack([r[3] for r in rows]),
        optimized_layouts=np.stack([r[4] for r in rows]),
        n_random_layouts=int(n_random_layouts),
        optimizer_budget=budget,
        optimizer_time_limit_s=limit,
        optimizer_timed_out=np.array([r[5] for r in rows], dtype=bool),
        heuristic_kmeans_episode_ee_mbit_per_j=np.array([r[6] for r in rows]),
        heuristic_kmeans_deployment_ee_mbit_per_j=np.array([r[7] for r in rows]),
        heuristic_optimized_episode_ee_mbit_per_j=np.array([r[8] for r in rows]),
        heuristic_optimized_deployment_ee_mbit_per_j=np.array([r[9] for r in rows]),
        kmeans_wall_s=np.array([r[10] for r in rows]),
        optimizer_wall_s=np.array([r[11] for r in rows]),
    )


def clear_reference_cache() -> None:
    """Forget the cached references (e.g. after changing env.references)."""
    _episode_references.cache_clear()


# ============================================================================================== scores
def normalized_score(ee: Any, random_ee: Any, kmeans_ee: Any) -> np.ndarray:
    """(EE - EE_random) / (EE_kmeans - EE_random), elementwise: 0 at random level, 1 at k-means level.

    The one implementation (``score_deployment``, the tables of ``compare`` / ``reproduce`` and ``evaluate`` call
    it); a NaN reference (a missing one) gives NaN, without a warning.
    """
    ee, r, k = (np.asarray(a, dtype=np.float64) for a in (ee, random_ee, kmeans_ee))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (ee - r) / (k - r)


def fraction_of_optimized(ee: Any, optimized_ee: Any) -> np.ndarray:
    """EE / EE_optimized, elementwise (NaN where the optimizer did not run, without a warning)."""
    ee, opt = (np.asarray(a, dtype=np.float64) for a in (ee, optimized_ee))
    with np.errstate(divide="ignore", invalid="ignore"):
        return ee / opt


@dataclass(frozen=True)
class DeploymentScores:
    """An algorithm's deployment EE against the references, episode by episode (same seeds)."""

    seeds: np.ndarray  #: (n,)
    deployment_ee_mbit_per_j: np.ndarray  #: (n,)
    random_ee_mbit_per_j: np.ndarray  #: (n,)
    kmeans_ee_mbit_per_j: np.ndarray  #: (n,)
    optimized_ee_mbit_per_j: np.ndarray  #: (n,)
    fraction_of_optimized: np.ndarray  #: (n,) deployment EE / optimized EE
    normalized_score: np.ndarray  #: (n,) (EE - EE_random) / (EE_kmeans - EE_random)

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        return {
            name: mean_confidence_interval(getattr(self, name), confidence)
            for name in ("deployment_ee_mbit_per_j", "fraction_of_optimized", "normalized_score")
        }


def score_deployment(result: EvaluationResult, references: ReferenceScores) -> DeploymentScores:
    """Pair each evaluation episode with its references: fraction of optimized EE and normalised score.

    Raises:
        ValueError: if ``result`` and ``references`` were not computed for the same config and episode seeds.
    """
    if result.config != references.config:
        raise ValueError("result and references were computed for different configs")
    if not np.array_equal(result.seeds, references.seeds):
        raise ValueError(
            f"result seeds {result.seeds.tolist()} differ from reference seeds {references.seeds.tolist()}: "
            "call reference_scores with the evaluation's seed and n_episodes"
        )
    ee = result.deployment_ee_mbit_per_j
    return DeploymentScores(
        seeds=result.seeds.copy(),
        deployment_ee_mbit_per_j=ee.copy(),
        random_ee_mbit_per_j=references.random_ee_mbit_per_j.copy(),
        kmeans_ee_mbit_per_j=references.kmeans_ee_mbit_per_j.copy(),
        optimized_ee_mbit_per_j=references.optimized_ee_mbit_per_j.copy(),
        fraction_of_optimized=fraction_of_optimized(ee, references.optimized_ee_mbit_per_j),
        normalized_score=normalized_score(ee, references.random_ee_mbit_per_j, references.kmeans_ee_mbit_per_j),
    )
