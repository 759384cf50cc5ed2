"""Per-agent credit from the simulator: each AeBS's marginal contribution to the configured objective.

The shared reward tells no AeBS what it did. Its marginal contribution does (difference rewards, Wolpert & Tumer
2002; COMA's counterfactual baseline): D_m = G(layout) − G(layout without AeBS m), where G is the configured
objective (the EE under ``"ee"``, docs/MODEL.md §10) and "without AeBS m" means its UEs re-associate to the others
by the same rule (Eq. 5) and its power leaves the total. The simulator computes it exactly, all M counterfactual
layouts (of M − 1 AeBSs) in one batched physics call.

The env's ``AeBSConfig(agent_reward="difference")`` rewards each agent of the PettingZoo env with its D_m (the joint
envs keep the team reward and carry the M values in ``info["marginal_contribution_mbit_per_j"]``); docs/BENCHMARKS.md
has its cost.
"""

from __future__ import annotations

import numpy as np

from env import physics, qos
from env.config import AeBSConfig


def marginal_contributions(
    aebs_xy: np.ndarray,
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    speed_mps: np.ndarray | None = None,
    *,
    full: physics.DeploymentMetrics | None = None,
) -> np.ndarray:
    """D_m, bit/J, of every AeBS of one or many layouts: the objective minus the objective without AeBS m.

    Args:
        aebs_xy: (..., M, 2) AeBS positions in m, M >= 2.
        ue_xy: (U, 2) or (..., U, 2) UE positions in m.
        tx_power_w: (..., M) transmit powers in W.
        config: the model parameters and the objective (``config.objective``).
        speed_mps: (..., M) horizontal speeds in m/s, or None to hover.
        full: the metrics of this very layout, when the caller has them (the env's step evaluated it already):
            they stand for the first of the M + 1 evaluations.

    Returns:
        (..., M) float64: positive where the layout is better with AeBS m than without it.

    Raises:
        ValueError: fewer than 2 AeBSs, or the shape errors of :func:`env.physics.evaluate_deployment`.
    """
    aebs = np.asarray(aebs_xy, dtype=np.float64)
    if aebs.ndim < 2 or aebs.shape[-1] != 2 or aebs.shape[-2] < 2:
        raise ValueError(f"aebs_xy must have shape (..., M, 2) with M >= 2, got {aebs.shape}")
    m = aebs.shape[-2]
    if full is None:
        full = physics.evaluate_deployment(aebs, ue_xy, tx_power_w, config, speed_mps)
    # the M counterfactual layouts of M - 1 AeBSs as one more leading axis: (..., M, M - 1, ...)
    others = np.array([[j for j in range(m) if j != i] for i in range(m)], dtype=np.intp)
    tx = np.broadcast_to(np.asarray(tx_power_w, dtype=np.float64), aebs.shape[:-1])
    ue = np.asarray(ue_xy, dtype=np.float64)
    speed = None if speed_mps is None else np.broadcast_to(np.asarray(speed_mps, np.float64), aebs.shape[:-1])
    without = physics.evaluate_deployment(
        aebs[..., others, :], ue if ue.ndim == 2 else ue[..., None, :, :], tx[..., others], config,
        None if speed is None else speed[..., others])
    value = qos.objective_value(full.energy_efficiency, full.rate_shortfall, config)
    counterfactual = qos.objective_value(without.energy_efficiency, without.rate_shortfall, config)
    return np.asarray(value)[..., None] - counterfactual
