"""What each user gets (docs/MODEL.md §10): per-UE rate statistics and the QoS-constrained objective.

The paper's objective, the system energy efficiency, is blind to how the capacity is shared: its optimum parks most
AeBSs on a few UEs and leaves a third of the users below 10 Mbit/s (docs/MODEL.md §10). The functions here say what
the users get, from the per-UE rates of Eq. (6) (``DeploymentMetrics.ue_rate_bps``), over the last axis, for one
layout or any batch of them:

* :func:`jain_index`: Jain's fairness index (sum r)^2 / (U sum r^2), 1 for equal rates, 1/U when one UE has all;
* :func:`rate_quantile`: a quantile of the UE rates (numpy's default linear interpolation); the median and the
  5th percentile are reported everywhere;
* :func:`coverage`: the fraction of UEs at or above the minimum rate;
* :func:`rate_shortfall`: the mean relative shortfall, mean_u max(0, 1 - r_u / r_min), 0 when every UE meets it.

:func:`objective_value` is the configured objective (``AeBSConfig.objective``): the hover or flying EE itself
under ``"ee"`` (the paper), and under ``"ee_qos"`` the EE minus ``qos_penalty_mbit_per_j`` Mbit/J per unit of
rate shortfall, an exact-penalty relaxation of "maximise EE subject to r_u >= r_min for every UE" (docs/MODEL.md §10
says why this formulation).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from env.config import AeBSConfig

#: The quantile reported as "the 5th percentile" (the cell-edge user of the cellular literature).
EDGE_QUANTILE = 0.05


def jain_index(rates_bps: np.ndarray) -> np.ndarray:
    """Jain's fairness index of the rates over the last axis, in [1/U, 1]; equal rates give 1 (all zero too)."""
    r = np.asarray(rates_bps, dtype=np.float64)
    total = np.add.reduce(r, axis=-1)
    squares = np.einsum("...u,...u->...", r, r)
    # ufuncs with ``where`` instead of errstate + np.where: this runs on every env step
    return np.divide(total * total, r.shape[-1] * squares, out=np.ones(np.shape(total)), where=squares > 0.0)


def rate_quantile(rates_bps: np.ndarray, q: float) -> np.ndarray:
    """Quantile ``q`` in [0, 1] of the rates over the last axis (linear interpolation between order statistics)."""
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"q must be in [0, 1], got {q!r}")
    return sorted_quantiles(np.sort(np.asarray(rates_bps, dtype=np.float64), axis=-1), (q,))[0]


def sorted_quantiles(sorted_rates: np.ndarray, qs: tuple[float, ...]) -> list[np.ndarray]:
    """Quantiles ``qs`` of rates already sorted along the last axis, numpy's default (linear) rule: one sort serves
    every quantile (on the env's hot path ``np.quantile``'s per-call overhead dwarfs sorting 100 values)."""
    n = sorted_rates.shape[-1]
    out = []
    for q in qs:
        position = q * (n - 1)
        low = int(np.floor(position))
        high = min(low + 1, n - 1)
        a, b = sorted_rates[..., low], sorted_rates[..., high]
        out.append(a + (b - a) * (position - low))
    return out


def coverage(rates_bps: np.ndarray, min_rate_bps: float) -> np.ndarray:
    """Fraction of UEs whose rate is at or above ``min_rate_bps`` (over the last axis)."""
    r = np.asarray(rates_bps)
    return np.count_nonzero(r >= min_rate_bps, axis=-1) / r.shape[-1]


def rate_shortfall(rates_bps: np.ndarray, min_rate_bps: float) -> np.ndarray:
    """Mean relative shortfall mean_u max(0, 1 - r_u / r_min) over the last axis: 0 when every UE meets the
    minimum, 1 when every UE gets nothing; 0 for ``min_rate_bps == 0``."""
    if min_rate_bps <= 0.0:
        return np.zeros(np.shape(rates_bps)[:-1])
    r = np.asarray(rates_bps, dtype=np.float64)
    gap = np.subtract(1.0, r / min_rate_bps)
    np.maximum(gap, 0.0, out=gap)
    return np.add.reduce(gap, axis=-1) / r.shape[-1]


def below_min_per_aebs(association: np.ndarray, rates_bps: np.ndarray, n_aebs: int, min_rate_bps: float) -> np.ndarray:
    """(..., M) number of UEs each AeBS serves below ``min_rate_bps`` (``association``: (..., U) serving AeBS)."""
    assoc = np.asarray(association)
    below = np.asarray(rates_bps) < min_rate_bps
    lead = assoc.shape[:-1]
    n_layouts = int(np.prod(lead, dtype=np.int64))
    offset = assoc.reshape(n_layouts, -1) + (np.arange(n_layouts) * n_aebs)[:, None]
    counts = np.bincount(offset[below.reshape(n_layouts, -1)], minlength=n_layouts * n_aebs)
    return counts.reshape(lead + (n_aebs,))


#: The per-user metrics every result and table reports, by name (rates in Mbit/s), and the objective.
PER_USER_METRICS: tuple[str, ...] = ("coverage", "jain_index", "median_rate_mbps", "p5_rate_mbps")


def per_user_metrics(metrics: Any, config: AeBSConfig) -> dict[str, np.ndarray]:
    """:data:`PER_USER_METRICS` and ``objective_mbit_per_j`` (the hover objective) of evaluated layouts
    (``metrics``: the :class:`env.physics.DeploymentMetrics` of hovering AeBSs, ``speed_mps=None``)."""
    return {
        "coverage": metrics.coverage,
        "jain_index": metrics.jain_index,
        "median_rate_mbps": metrics.median_rate_bps * 1e-6,
        "p5_rate_mbps": metrics.p5_rate_bps * 1e-6,
        "objective_mbit_per_j": objective_value(metrics.energy_efficiency * 1e-6, metrics.rate_shortfall, config,
                                                ee_per_mbit_per_j=1.0),
    }


def objective_value(ee: np.ndarray, shortfall: np.ndarray, config: AeBSConfig, ee_per_mbit_per_j: float = 1e6
                    ) -> np.ndarray:
    """The configured objective of layouts with energy efficiency ``ee`` and rate shortfall ``shortfall``
    (:func:`rate_shortfall` at ``config.min_rate_bps``), in the unit of ``ee`` (bit/J by default; pass
    ``ee_per_mbit_per_j=1.0`` for Mbit/J): the EE itself under ``"ee"``."""
    if config.objective == "ee":
        return ee
    return ee - config.qos_penalty_mbit_per_j * ee_per_mbit_per_j * shortfall
