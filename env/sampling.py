"""Random draws of the scenario: UE layout, transmit powers and separated AeBS positions (docs/MODEL.md §2.4, §6)."""

from __future__ import annotations

import numpy as np

from env.config import AeBSConfig

#: Redraw rounds before giving up on a separated layout; AeBSConfig caps the packing density, so this never binds
#: in practice (at the densest allowed packing a round succeeds for most points).
_MAX_REDRAW_ROUNDS = 1000


def sample_ues(config: AeBSConfig, rng: np.random.Generator) -> np.ndarray:
    """UE positions (n_ues, 2) in m, i.i.d. uniform on the square [0, area_m]^2."""
    return rng.uniform(0.0, config.area_m, size=(config.n_ues, 2))


def sample_tx_power(config: AeBSConfig, rng: np.random.Generator) -> np.ndarray:
    """Transmit power (n_aebs,) in W: N(mean, std^2), truncated below at ``tx_power_min_w``."""
    draw = rng.normal(config.tx_power_mean_w, config.tx_power_std_w, size=config.n_aebs)
    return np.maximum(draw, config.tx_power_min_w)


def pairwise_distance_m(xy: np.ndarray) -> np.ndarray:
    """(..., M, M) horizontal distances between the rows of ``xy`` (..., M, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    # Per coordinate: broadcasting over a trailing axis of length 2 is several times slower in numpy.
    d2 = np.subtract(xy[..., :, None, 0], xy[..., None, :, 0])
    d2 *= d2
    dy = np.subtract(xy[..., :, None, 1], xy[..., None, :, 1])
    dy *= dy
    d2 += dy
    return np.sqrt(d2, out=d2)


def too_close(xy: np.ndarray, min_separation_m: float) -> np.ndarray:
    """(..., M) bool: AeBSs closer than ``min_separation_m`` to some other AeBS."""
    dist = pairwise_distance_m(xy)
    n = xy.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = np.inf
    return (dist < min_separation_m).any(axis=-1)


def sample_separated_positions(config: AeBSConfig, rng: np.random.Generator, n_layouts: int | None = None) -> np.ndarray:
    """AeBS positions (M, 2), or (n_layouts, M, 2), uniform on the square with all pairs >= min_separation_m.

    Rejection sampling (Alg. 1 line 5): only the offending points are redrawn, all layouts at once.
    """
    shape = (config.n_aebs, 2) if n_layouts is None else (n_layouts, config.n_aebs, 2)
    xy = rng.uniform(0.0, config.area_m, size=shape)
    if config.min_separation_m == 0.0 or config.n_aebs == 1:
        return xy
    for _ in range(_MAX_REDRAW_ROUNDS):
        bad = too_close(xy, config.min_separation_m)
        if not bad.any():
            return xy
        # Redraw every offender; a pair both redrawn could still collide, hence the loop.
        xy[bad] = rng.uniform(0.0, config.area_m, size=(int(bad.sum()), 2))
    raise RuntimeError(
        f"could not place {config.n_aebs} AeBSs {config.min_separation_m} m apart in {_MAX_REDRAW_ROUNDS} rounds"
    )
