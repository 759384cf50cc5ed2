"""Evaluation on held-out UE layouts (seeds no training run or regular evaluation uses), scored against the
references of the same episodes. See :mod:`env.evaluation`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from env import AeBSConfig
from env import references as refs
from env.evaluation.episodes import EvaluationResult, evaluate_deployment_policy
from env.evaluation.references import DeploymentScores, ReferenceScores, reference_scores, score_deployment

# ============================================================================================== held-out layouts
#: Reset seed of the first held-out evaluation episode. Training envs are seeded with the run's seed (+ the copy
#: index) and the regular evaluation starts at 100000; the held-out episodes start far above both, so their UE
#: layouts come from seeds no training run or regular evaluation uses.
HELD_OUT_SEED = 9_000_000
#: The UE distributions of the held-out set (:data:`env.config.UE_DISTRIBUTIONS`).
HELD_OUT_DISTRIBUTIONS: tuple[str, ...] = ("uniform", "hotspots")


def held_out_config(config: AeBSConfig, distribution: str) -> AeBSConfig:
    """The config of the held-out episodes of ``distribution``: ``config`` with a fresh UE layout of that
    distribution per episode (``resample_ues=True``; the hotspot fields are ``config``'s).

    Raises:
        ValueError: on an unknown distribution, or when a model trained on ``config`` could not be run on it (its
            global state would lack the UE histogram: obs_mode="paper" without ``resample_ues``).
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    if distribution not in HELD_OUT_DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {list(HELD_OUT_DISTRIBUTIONS)}, got {distribution!r}")
    held = config.replace(resample_ues=True, ue_distribution=distribution)
    if held.state_dim != config.state_dim:
        raise ValueError(
            "held-out layouts need a model whose global state carries the UE histogram (obs_mode='local', or "
            f"resample_ues=True in training); this config has obs_mode={config.obs_mode!r} and resample_ues=False"
        )
    return held


@dataclass(frozen=True)
class HeldOutEvaluation:
    """One policy on the held-out layouts of one distribution, with the references on the same layouts."""

    distribution: str
    result: EvaluationResult
    references: ReferenceScores
    scores: DeploymentScores


def evaluate_held_out(
    policy: Any,
    config: AeBSConfig,
    n_episodes: int = 10,
    seed: int = HELD_OUT_SEED,
    *,
    distributions: tuple[str, ...] = HELD_OUT_DISTRIBUTIONS,
    deterministic: bool = True,
    n_random_layouts: int = 500,
    optimizer_starts: int | None = 8,
    optimizer_time_limit_s: float | None = refs.OPTIMIZER_TIME_LIMIT_S,
) -> dict[str, HeldOutEvaluation]:
    """Score ``policy`` (trained on ``config``) on UE layouts it never saw: for each distribution, ``n_episodes``
    episodes of :func:`held_out_config`, reset with seeds ``seed ..`` (each a fresh layout), scored against the
    random / k-means / optimized layouts of the same episodes (:func:`reference_scores`, :func:`score_deployment`).

    :return: ``{distribution: HeldOutEvaluation}``.
    """
    out = {}
    for distribution in distributions:
        held = held_out_config(config, distribution)
        result = evaluate_deployment_policy(policy, held, n_episodes=n_episodes, seed=seed,
                                            deterministic=deterministic)
        references = reference_scores(held, seed=seed, n_episodes=n_episodes, n_random_layouts=n_random_layouts,
                                      optimizer_starts=optimizer_starts, optimizer_time_limit_s=optimizer_time_limit_s)
        out[distribution] = HeldOutEvaluation(distribution, result, references, score_deployment(result, references))
    return out
