"""The references of every evaluation episode (random / k-means / k-means snapped / its best restart by the
objective / optimized layouts, the energy-aware heuristic flying to the k-means, snapped and optimized sites, and
what each gives every user) and the scores against them (fraction of optimized, normalised score). See
:mod:`env.evaluation`.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from env import AeBSConfig, MultiAeBSParallelEnv, qos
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
    optimizer_starts: int | None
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
    #: (n,) k-means with each AeBS moved onto its nearest UE (:func:`env.references.kmeans_snapped_layout`) ...
    kmeans_snapped_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kmeans_snapped_layouts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))  #: (n, M, 2) m
    #: (n,) ... and the energy-aware heuristic flying to its sites
    heuristic_kmeans_snapped_episode_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heuristic_kmeans_snapped_deployment_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kmeans_snapped_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) the best of the same restarts by the hover objective at the episode's powers
    #: (``kmeans_snapped_layout(select="objective")``, issue 21): never below k-means snapped in the objective
    kmeans_snapped_best_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kmeans_snapped_best_layouts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))  #: (n, M, 2) m
    kmeans_snapped_best_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: ``"<reference>_<metric>"`` -> (n,): for every reference of :data:`PER_USER_REFERENCES`, the per-user metrics
    #: (``env.qos.PER_USER_METRICS``) and the configured objective ``objective_mbit_per_j`` of its layout, hovering
    #: (random: the mean over its layouts); NaN for the optimized ones when the optimizer was skipped
    per_user: dict[str, np.ndarray] = field(default_factory=dict)

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        names = ("random_ee_mbit_per_j", "kmeans_ee_mbit_per_j", "kmeans_snapped_ee_mbit_per_j",
                 "kmeans_snapped_best_ee_mbit_per_j",
                 "optimized_ee_mbit_per_j", "heuristic_kmeans_episode_ee_mbit_per_j",
                 "heuristic_kmeans_deployment_ee_mbit_per_j", "heuristic_kmeans_snapped_episode_ee_mbit_per_j",
                 "heuristic_kmeans_snapped_deployment_ee_mbit_per_j", "heuristic_optimized_episode_ee_mbit_per_j",
                 "heuristic_optimized_deployment_ee_mbit_per_j")
        out = {name: mean_confidence_interval(getattr(self, name), confidence) for name in names}
        out.update({name: mean_confidence_interval(v, confidence) for name, v in self.per_user.items()})
        return out


#: Salt of the references' RNG streams, so they never coincide with the env's stream of the same seed.
_REFERENCE_SALT = 0x5E9_2023


def _episode_state(config: AeBSConfig, episode_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """UE positions and transmit powers of the episode reset with ``episode_seed`` (what the policies face)."""
    env = MultiAeBSParallelEnv(config)
    env.reset(seed=episode_seed)
    return env.ue_xy.copy(), env.tx_power_w.copy()


#: The reference layouts and flights whose per-user metrics :class:`ReferenceScores` keeps (``per_user``).
PER_USER_REFERENCES: tuple[str, ...] = ("random", "kmeans", "kmeans_snapped", "kmeans_snapped_best", "optimized",
                                        "heuristic_kmeans", "heuristic_kmeans_snapped", "heuristic_optimized")


def _nan_per_user() -> dict[str, float]:
    return {k: math.nan for k in (*qos.PER_USER_METRICS, "objective_mbit_per_j")}


def _per_user(metrics: Any, config: AeBSConfig) -> dict[str, float]:
    """The per-user metrics and the objective of one evaluated hovering layout, or their means over a batch."""
    return {k: float(np.mean(v)) for k, v in qos.per_user_metrics(metrics, config).items()}


@functools.lru_cache(maxsize=4096)
def _episode_references(
    config: AeBSConfig,
    episode_seed: int,
    n_random_layouts: int,
    optimizer_starts: int | None,
    optimizer_time_limit_s: float | None,
) -> dict[str, Any]:
    """The references of one episode: the EE (bit/J) and the layout of random (mean EE), k-means, k-means snapped,
    its best restart by the objective and optimized, whether the optimizer timed out, the heuristic's episode and
    deployment EE (Mbit/J) to the k-means, snapped and optimized sites, the wall time of computing each layout (s;
    NaN when skipped), and the per-user metrics of each (``per_user``: reference -> metric -> value).

    Cached per argument tuple (``AeBSConfig`` is frozen, hence hashable): the optimizer costs seconds per episode.
    The references draw from independent streams, so changing the optimizer's starts leaves the random and k-means
    numbers unchanged. The heuristic is deterministic (no stream): it flies the episode itself, through
    :func:`evaluate_deployment_policy` with the episode's seed, as the learners are scored.
    """
    ue_xy, tx_power_w = _episode_state(config, episode_seed)
    streams = np.random.SeedSequence([_REFERENCE_SALT, episode_seed]).spawn(4)
    rng_random, rng_kmeans, rng_opt, rng_snapped = (np.random.default_rng(s) for s in streams)
    # the best snapped restart draws k-means snapped's stream again: the same restarts, so it is never below it
    rng_best = np.random.default_rng(streams[3])
    random_xy = refs.random_layouts(config, rng_random, n_random_layouts)  # what refs.mean_random_ee draws
    random_metrics = evaluate_deployment(random_xy, ue_xy, tx_power_w, config)
    per_user = {"random": _per_user(random_metrics, config)}
    out: dict[str, Any] = {"random_ee": float(np.mean(random_metrics.energy_efficiency)), "per_user": per_user}
    best_snapped = functools.partial(refs.kmeans_snapped_layout, select="objective", tx_power_w=tx_power_w)
    for name, make, rng in (("kmeans", refs.kmeans_layout, rng_kmeans),
                            ("kmeans_snapped", refs.kmeans_snapped_layout, rng_snapped),
                            ("kmeans_snapped_best", best_snapped, rng_best)):
        t0 = time.perf_counter()
        xy = make(ue_xy, config, rng)
        out[f"{name}_s"] = time.perf_counter() - t0
        metrics = evaluate_deployment(xy, ue_xy, tx_power_w, config)
        out[f"{name}_ee"], out[f"{name}_xy"] = float(metrics.energy_efficiency), xy
        per_user[name] = _per_user(metrics, config)
    if optimizer_starts is None:
        out.update(optimized_xy=np.full_like(out["kmeans_xy"], np.nan), optimized_ee=math.nan, timed_out=False,
                   optimized_s=math.nan)
        per_user["optimized"] = _nan_per_user()
    else:
        t0 = time.perf_counter()
        res = refs.optimize_layout(
            ue_xy, tx_power_w, config, rng_opt, n_starts=optimizer_starts, time_limit_s=optimizer_time_limit_s
        )
        out.update(optimized_s=time.perf_counter() - t0, optimized_xy=res.layout,
                   optimized_ee=float(res.energy_efficiency), timed_out=bool(res.timed_out))
        per_user["optimized"] = _per_user(evaluate_deployment(res.layout, ue_xy, tx_power_w, config), config)
    for name in ("kmeans", "kmeans_snapped", "optimized"):
        if name == "optimized" and optimizer_starts is None:
            out["heuristic_optimized"], per_user["heuristic_optimized"] = (math.nan, math.nan), _nan_per_user()
            continue
        out[f"heuristic_{name}"], per_user[f"heuristic_{name}"] = _heuristic_episode(
            config, episode_seed, out[f"{name}_xy"])
    for name in ("kmeans", "kmeans_snapped", "kmeans_snapped_best", "optimized"):
        out[f"{name}_xy"].setflags(write=False)  # cached: callers must not mutate
    return out


def _heuristic_episode(config: AeBSConfig, episode_seed: int, sites_xy: np.ndarray
                       ) -> tuple[tuple[float, float], dict[str, float]]:
    """((episode EE, deployment EE) in Mbit/J, per-user metrics of where it ended) of :func:`energy_aware_policy`
    to ``sites_xy`` in one episode."""
    # the heuristic flies moves: under hint_residual_m the same physics with the action read as the move itself
    flight_config = replace(config, hint_residual_m=0.0, hint_snap_to_ue=False)
    result = evaluate_deployment_policy(energy_aware_policy(sites_xy), flight_config, n_episodes=1, seed=episode_seed)
    per_user = {k: float(getattr(result, f"deployment_{k}")[0]) for k in qos.PER_USER_METRICS}
    per_user["objective_mbit_per_j"] = float(result.deployment_objective_mbit_per_j[0])
    return (float(result.episode_ee_mbit_per_j[0]), float(result.deployment_ee_mbit_per_j[0])), per_user


def reference_scores(
    config: AeBSConfig,
    seed: int = 0,
    n_episodes: int = 10,
    *,
    n_random_layouts: int = 500,
    optimizer_starts: int | None = 8,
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
        optimizer_starts: starts of :func:`env.references.optimize_layout` (spec: 8, ~10 s per episode at M = 10);
            ``None`` skips the optimizer (optimized EE = NaN).
        optimizer_time_limit_s: wall-clock safety net of one optimizer run (None: none). The optimizer's work is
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
    if optimizer_starts is not None and (
        isinstance(optimizer_starts, bool) or not isinstance(optimizer_starts, (int, np.integer)) or optimizer_starts < 1
    ):
        raise ValueError(f"optimizer_starts must be an int >= 1 or None, got {optimizer_starts!r}")
    starts = None if optimizer_starts is None else int(optimizer_starts)
    limit = None if optimizer_time_limit_s is None else float(optimizer_time_limit_s)
    rows = [_episode_references(config, s, int(n_random_layouts), starts, limit) for s in range(seed, seed + n_episodes)]
    to_mbit = 1e-6

    def col(key: str, scale: float = 1.0, index: int | None = None, dtype: Any = np.float64) -> np.ndarray:
        values = [r[key] if index is None else r[key][index] for r in rows]
        return np.array(values, dtype=dtype) * scale if scale != 1.0 else np.array(values, dtype=dtype)

    return ReferenceScores(
        config=config,
        seeds=np.arange(seed, seed + n_episodes),
        random_ee_mbit_per_j=col("random_ee", to_mbit),
        kmeans_ee_mbit_per_j=col("kmeans_ee", to_mbit),
        optimized_ee_mbit_per_j=col("optimized_ee", to_mbit),
        kmeans_layouts=np.stack([r["kmeans_xy"] for r in rows]),
        optimized_layouts=np.stack([r["optimized_xy"] for r in rows]),
        n_random_layouts=int(n_random_layouts),
        optimizer_starts=starts,
        optimizer_time_limit_s=limit,
        optimizer_timed_out=col("timed_out", dtype=bool),
        heuristic_kmeans_episode_ee_mbit_per_j=col("heuristic_kmeans", index=0),
        heuristic_kmeans_deployment_ee_mbit_per_j=col("heuristic_kmeans", index=1),
        heuristic_optimized_episode_ee_mbit_per_j=col("heuristic_optimized", index=0),
        heuristic_optimized_deployment_ee_mbit_per_j=col("heuristic_optimized", index=1),
        kmeans_wall_s=col("kmeans_s"),
        optimizer_wall_s=col("optimized_s"),
        kmeans_snapped_ee_mbit_per_j=col("kmeans_snapped_ee", to_mbit),
        kmeans_snapped_layouts=np.stack([r["kmeans_snapped_xy"] for r in rows]),
        heuristic_kmeans_snapped_episode_ee_mbit_per_j=col("heuristic_kmeans_snapped", index=0),
        heuristic_kmeans_snapped_deployment_ee_mbit_per_j=col("heuristic_kmeans_snapped", index=1),
        kmeans_snapped_wall_s=col("kmeans_snapped_s"),
        kmeans_snapped_best_ee_mbit_per_j=col("kmeans_snapped_best_ee", to_mbit),
        kmeans_snapped_best_layouts=np.stack([r["kmeans_snapped_best_xy"] for r in rows]),
        kmeans_snapped_best_wall_s=col("kmeans_snapped_best_s"),
        per_user={f"{ref}_{metric}": np.array([r["per_user"][ref][metric] for r in rows])
                  for ref in PER_USER_REFERENCES for metric in (*qos.PER_USER_METRICS, "objective_mbit_per_j")},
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
    """EE / EE_optimized (or objective / the optimized layout's objective), elementwise (NaN where the optimizer
    did not run, without a warning)."""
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
    #: (n,) deployment objective / the optimized layout's objective (config.objective; = fraction_of_optimized
    #: under "ee")
    fraction_of_optimized_objective: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        return {
            name: mean_confidence_interval(getattr(self, name), confidence)
            for name in ("deployment_ee_mbit_per_j", "fraction_of_optimized", "normalized_score",
                         "fraction_of_optimized_objective")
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
        fraction_of_optimized_objective=fraction_of_optimized(
            result.deployment_objective_mbit_per_j, references.per_user["optimized_objective_mbit_per_j"]),
    )
