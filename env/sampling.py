"""Random draws of the scenario: UE layout, transmit powers and separated AeBS positions (docs/MODEL.md §2.4, §6)."""

from __future__ import annotations

import numpy as np

from env.config import AeBSConfig

#: Redraw rounds before giving up on a separated layout; AeBSConfig caps the packing density, so this never binds
#: in practice (at the densest allowed packing a round succeeds for most points).
_MAX_REDRAW_ROUNDS = 1000


def sample_ues(config: AeBSConfig, rng: np.random.Generator) -> np.ndarray:
    """UE positions (n_ues, 2) in m, drawn by ``config.ue_distribution``: i.i.d. uniform on the square
    [0, area_m]^2 ("uniform"), or the Gaussian mixture of :func:`sample_hotspot_ues` ("hotspots")."""
    if config.ue_distribution == "hotspots":
        return sample_hotspot_ues(config, rng)[0]
    return rng.uniform(0.0, config.area_m, size=(config.n_ues, 2))


def sample_hotspot_ues(config: AeBSConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A "hotspots" layout: (UE positions (n_ues, 2) m, hotspot centres (n_hotspots, 2) m, hotspot of each UE
    (n_ues,) int, -1 for the uniform background).

    Exactly round(hotspot_fraction * n_ues) UEs (so the fraction holds per layout, not only on average) each pick a
    hotspot uniformly and lie at its centre plus N(0, hotspot_spread_m^2) per axis; the others are uniform on the
    square. Centres are uniform on the square inset by min(3 spread, area / 4), so a cluster is rarely cut by the
    boundary and its spread is the configured one; a UE drawn outside the area is redrawn from its own cluster
    (truncated Gaussian), so every UE lies inside.
    """
    area = config.area_m
    spread = config.hotspot_spread_m
    inset = min(3.0 * spread, area / 4.0)
    centres = rng.uniform(inset, area - inset, size=(config.n_hotspots, 2))
    n_hot = int(round(config.hotspot_fraction * config.n_ues))
    label = np.full(config.n_ues, -1, dtype=np.intp)
    label[:n_hot] = rng.integers(0, config.n_hotspots, size=n_hot)
    xy = np.empty((config.n_ues, 2))
    xy[n_hot:] = rng.uniform(0.0, area, size=(config.n_ues - n_hot, 2))
    hot = xy[:n_hot]
    hot[:] = centres[label[:n_hot]] + rng.normal(0.0, spread, size=(n_hot, 2))
    for _ in range(_MAX_REDRAW_ROUNDS):
        outside = ((hot < 0.0) | (hot > area)).any(axis=1)
        if not outside.any():
            break
        hot[outside] = centres[label[:n_hot][outside]] + rng.normal(0.0, spread, size=(int(outside.sum()), 2))
    else:  # a centre is >= min(3 spread, area / 4) inside with spread <= area: a draw lands inside with P >= ~0.3
        np.clip(hot, 0.0, area, out=hot)
    # shuffled, so the UE index carries no information about hotspot membership
    order = rng.permutation(config.n_ues)
    return xy[order], centres, label[order]


def check_ue_layout(config: AeBSConfig, ue_xy: object, name: str = "ue_xy") -> np.ndarray:
    """A measured UE layout as the simulation's (n_ues, 2) float64 array in m (a copy).

    Raises:
        ValueError: unless ``ue_xy`` is numeric of shape (n_ues, 2), finite and inside [0, area_m]^2.
    """
    try:
        raw = np.asarray(ue_xy)
        if raw.dtype.kind == "c":
            raise ValueError(f"{name} must be real numbers, got complex values ({raw.dtype})")
        arr = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        if "complex" in str(exc):
            raise
        raise ValueError(f"{name} must be a numeric array of shape ({config.n_ues}, 2), got {type(ue_xy).__name__}") \
            from None
    if arr.shape != (config.n_ues, 2):
        raise ValueError(f"{name} must have shape ({config.n_ues}, 2) (n_ues, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {int((~np.isfinite(arr)).any(axis=1).sum())} UEs with NaN/inf")
    outside = ((arr < 0.0) | (arr > config.area_m)).any(axis=1)
    if outside.any():
        first = int(np.argmax(outside))
        raise ValueError(
            f"{name} must lie inside the area [0, {config.area_m:g}]^2 m, got {int(outside.sum())} UEs outside "
            f"(first: UE {first} at {arr[first].tolist()})"
        )
    return arr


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
