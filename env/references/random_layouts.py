"""The random reference (docs/MODEL.md §5): uniform layouts drawn as the env draws its initial positions, and the env's
sampling rules for UEs and transmit powers, so that references and env agree on a seed."""

from __future__ import annotations

import numpy as np

from env import sampling
from env.config import AeBSConfig
from env.physics import evaluate_deployment
from env.references.validation import RngLike, _as_rng, _check_config, _check_points, _check_positive_int, _check_tx


def sample_ues(config: AeBSConfig, rng: RngLike) -> np.ndarray:
    """UE positions by ``config.ue_distribution`` (uniform on [0, area_m]^2, docs/MODEL.md §2.4, or the hotspot
    mixture of :func:`env.sampling.sample_hotspot_ues`), shape (n_ues, 2) in m. Every reference below takes any
    (U, 2) layout, drawn or measured.

    The env draws them from ``np.random.default_rng(config.ue_seed)``; pass that generator to reproduce them.
    """
    return sampling.sample_ues(_check_config(config), _as_rng(rng))


def sample_tx_power(config: AeBSConfig, rng: RngLike) -> np.ndarray:
    """Transmit powers P_m ~ N(tx_power_mean_w, tx_power_std_w^2), truncated below at tx_power_min_w; shape (n_aebs,) W."""
    return sampling.sample_tx_power(_check_config(config), _as_rng(rng))

def random_layouts(config: AeBSConfig, rng: RngLike, n: int) -> np.ndarray:
    """``n`` independent random layouts, shape (n, M, 2) in m, drawn as the env draws its initial positions.

    Each layout is uniform on [0, area_m]^2 subject to all pairs being >= ``min_separation_m`` apart
    (docs/MODEL.md §2.4 "initial AeBS positions"), by vectorized rejection over all layouts at once
    (:func:`env.sampling.sample_separated_positions`).

    Raises:
        ValueError: if ``n`` is not an int >= 1.
    """
    cfg = _check_config(config)
    n = _check_positive_int("n", n)
    return sampling.sample_separated_positions(cfg, _as_rng(rng), n_layouts=n)


def random_layout(config: AeBSConfig, rng: RngLike) -> np.ndarray:
    """One random layout (M, 2) in m: uniform on the square, all pairs >= ``min_separation_m`` apart."""
    return random_layouts(config, rng, 1)[0]


def mean_random_ee(
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    rng: RngLike,
    n_layouts: int = 500,
) -> float:
    """Mean hover energy efficiency (bit/J) of ``n_layouts`` random layouts: the "random" reference of §5/§9.

    All layouts are scored in one batched :func:`evaluate_deployment` call. Give ``rng`` a stream independent
    of the one that drew the UEs: with the same seed the first layouts would reproduce the UE coordinates
    (AeBSs right above UEs), biasing the mean up by ~5 %.
    """
    cfg = _check_config(config)
    ue = _check_points("ue_xy", ue_xy)
    tx = _check_tx(tx_power_w, cfg)
    n_layouts = _check_positive_int("n_layouts", n_layouts)
    layouts = random_layouts(cfg, rng, n_layouts)
    return float(np.mean(evaluate_deployment(layouts, ue, tx, cfg).energy_efficiency))
