"""The k-means references (docs/MODEL.md §3, §5, §10): AeBSs at the centroids of the UEs, and k-means snapped (each
AeBS then moved onto its nearest UE); :func:`_separate` nudges any layout apart to ``min_separation_m``."""

from __future__ import annotations

import numpy as np

from env import physics, qos, sampling
from env.config import AeBSConfig
from env.references.validation import RngLike, _as_rng, _check_config, _check_points, _check_positive_int, _check_tx

#: How :func:`kmeans_snapped_layout` picks one of its k-means restarts: ``"inertia"`` the best k-means (the
#: reference), ``"objective"`` the snapped layout of highest hover objective (docs/MODEL.md §10).
SNAP_SELECTIONS: tuple[str, ...] = ("inertia", "objective")


def _separate(xy: np.ndarray, config: AeBSConfig, rng: np.random.Generator, max_iter: int = 200) -> np.ndarray:
    """Nudge points apart until all pairs are >= min_separation_m apart, staying inside the area.

    Each round pushes both points of every close pair away from each other by half the missing distance
    (plus 0.1 % so that rounding cannot leave them a hair too close); coincident points first get a small
    random jitter. Clipping at a wall can undo a push, so if nudging does not converge the remaining offenders
    are re-drawn uniformly (rejection, as in :func:`random_layouts`).
    """
    d_min = config.min_separation_m
    xy = np.clip(np.array(xy, dtype=np.float64), 0.0, config.area_m)
    n = xy.shape[0]
    if d_min <= 0.0 or n == 1:
        return xy
    off_diag = ~np.eye(n, dtype=bool)
    for _ in range(max_iter):
        diff = xy[:, None, :] - xy[None, :, :]  # [i, j] = x_i - x_j: pushes i away from j
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        close = (dist < d_min) & off_diag
        if not close.any():
            return xy
        coincident = np.any(close & (dist == 0.0), axis=1)
        if coincident.any():  # no direction to push along: jitter them apart first (distinct w.p. 1)
            xy[coincident] += rng.normal(scale=1e-3 * d_min, size=(int(coincident.sum()), 2))
            xy = np.clip(xy, 0.0, config.area_m)
            continue
        unit = diff / np.where(close, dist, 1.0)[..., None]
        push_m = np.where(close, 0.5 * (1.001 * d_min - dist), 0.0)
        xy = np.clip(xy + np.einsum("ij,ijk->ik", push_m, unit), 0.0, config.area_m)
    for _ in range(1000):
        bad = sampling.too_close(xy, d_min)
        if not bad.any():
            return xy
        xy[bad] = rng.uniform(0.0, config.area_m, size=(int(bad.sum()), 2))
    raise RuntimeError("could not separate the AeBSs to min_separation_m")


def _sq_dist(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(R, U, k) squared distances of ``points`` (U, 2) to each restart's ``centers`` (R, k, 2).

    The two axes are summed by hand: bit for bit ``np.sum((p - c) ** 2, axis=-1)`` (a sum of two terms is one
    addition either way), without its (R, U, k, 2) temporary and numpy's slow reduction over an axis of length 2."""
    dx = points[None, :, None, 0] - centers[:, None, :, 0]
    dy = points[None, :, None, 1] - centers[:, None, :, 1]
    return dx * dx + dy * dy


def _kmeans_pp_init(points: np.ndarray, k: int, n_init: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding for ``n_init`` independent restarts at once: (n_init, k, 2)."""
    n_pts = points.shape[0]
    rows = np.arange(n_init)
    centers = np.empty((n_init, k, 2))
    centers[:, 0] = points[rng.integers(0, n_pts, size=n_init)]
    d2 = np.sum((points[None] - centers[:, :1]) ** 2, axis=-1)  # (n_init, U) squared distance to nearest center
    for j in range(1, k):
        total = d2.sum(axis=1)
        # D^2 sampling; a restart whose points all sit on centers already (duplicates) falls back to uniform.
        weights = np.where(total[:, None] > 0, d2, 1.0)
        cum = np.cumsum(weights, axis=1)
        u = rng.random(n_init) * cum[:, -1]
        idx = np.minimum(np.sum(cum <= u[:, None], axis=1), n_pts - 1)
        centers[:, j] = points[idx]
        d2 = np.minimum(d2, np.sum((points[None] - centers[rows, j][:, None]) ** 2, axis=-1))
    return centers


def _kmeans_restarts(points: np.ndarray, k: int, rng: np.random.Generator, n_init: int, max_iter: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means with k-means++ init, all ``n_init`` restarts run side by side: their centers (n_init, k, 2)
    and inertias (n_init,)."""
    n_pts = points.shape[0]
    centers = _kmeans_pp_init(points, k, n_init, rng)
    rows = np.arange(n_init)[:, None]
    for _ in range(max_iter):
        d2 = _sq_dist(points, centers)  # (R, U, k)
        labels = np.argmin(d2, axis=-1)  # (R, U)
        flat = (labels + rows * k).ravel()
        counts = np.bincount(flat, minlength=n_init * k).reshape(n_init, k)
        sums = np.stack(
            [np.bincount(flat, weights=np.tile(points[:, c], n_init), minlength=n_init * k) for c in range(2)],
            axis=-1,
        ).reshape(n_init, k, 2)
        new = np.where(counts[..., None] > 0, sums / np.maximum(counts, 1)[..., None], centers)
        # An empty cluster takes over the point worst served by its center (standard repair); rare.
        for r, j in zip(*np.nonzero(counts == 0)):
            worst = int(np.argmax(d2[r, np.arange(n_pts), labels[r]]))
            new[r, j] = points[worst]
        if np.allclose(new, centers, rtol=0.0, atol=1e-9):
            centers = new
            break
        centers = new
    return centers, _sq_dist(points, centers).min(axis=-1).sum(axis=-1)


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator, n_init: int, max_iter: int) -> np.ndarray:
    """Lloyd's k-means with k-means++ init, all ``n_init`` restarts run side by side; best inertia wins."""
    centers, inertia = _kmeans_restarts(points, k, rng, n_init, max_iter)
    return centers[int(np.argmin(inertia))]


def kmeans_layout(
    ue_xy: np.ndarray,
    config: AeBSConfig,
    rng: RngLike,
    n_init: int = 10,
    max_iter: int = 100,
) -> np.ndarray:
    """AeBSs at the k-means centroids of the UEs (docs/MODEL.md §3, §5 "fair / achievable reference"), (M, 2) in m.

    Lloyd iterations from k-means++ seeding, ``n_init`` restarts (vectorized side by side), best inertia kept;
    the centroids are then nudged apart to ``min_separation_m`` and clipped to the area. With fewer UEs than
    AeBSs the UEs themselves are used and the remaining AeBSs are placed at random.
    """
    cfg = _check_config(config)
    ue = _check_points("ue_xy", ue_xy)
    n_init = _check_positive_int("n_init", n_init)
    max_iter = _check_positive_int("max_iter", max_iter)
    gen = _as_rng(rng)
    m = cfg.n_aebs
    if ue.shape[0] <= m:
        centers = np.concatenate([ue, gen.uniform(0.0, cfg.area_m, size=(m - ue.shape[0], 2))])
    else:
        centers = _kmeans(ue, m, gen, n_init, max_iter)
    return _separate(centers, cfg, gen)


def kmeans_snapped_layout(
    ue_xy: np.ndarray,
    config: AeBSConfig,
    rng: RngLike,
    n_init: int = 10,
    max_iter: int = 100,
    select: str = "inertia",
    tx_power_w: np.ndarray | None = None,
) -> np.ndarray:
    """k-means, then each AeBS moved onto its nearest UE (M, 2) in m: the first heuristic a user writes.

    A centroid serves its cluster from its middle; right above a UE the path loss to that UE vanishes, and the
    energy efficiency rises well above k-means's (docs/MODEL.md §10) while the clusters stay served. Two AeBSs
    that snap onto the same UE are nudged ``min_separation_m`` apart.

    ``select`` (:data:`SNAP_SELECTIONS`) says which of the ``n_init`` restarts is snapped. ``"inertia"`` (the
    reference) snaps the best k-means. ``"objective"`` snaps every restart and keeps the layout of highest hover
    objective (``config.objective``, :func:`env.qos.objective_value`) at the transmit powers ``tx_power_w`` (M,) W
    (None: every AeBS at ``tx_power_mean_w``), the first of equals. Why: which UE each AeBS lands on decides whether
    it carries a whole beam of close UEs, so the snapped layouts of equally good k-means differ widely in EE
    (docs/MODEL.md §10); choosing among them costs one batched evaluation. With no more UEs than AeBSs there is
    nothing to choose (k-means places the AeBSs on the UEs), and both selections give the same layout.
    """
    cfg = _check_config(config)
    ue = _check_points("ue_xy", ue_xy)
    if not isinstance(select, str) or select not in SNAP_SELECTIONS:
        raise ValueError(f"select must be one of {SNAP_SELECTIONS}, got {select!r}")
    if select == "inertia" and tx_power_w is not None:
        raise ValueError("tx_power_w applies to select='objective' only (the inertia ignores the powers), "
                         "got select='inertia' with tx_power_w")
    gen = _as_rng(rng)
    if select == "inertia" or ue.shape[0] <= cfg.n_aebs:
        centres = kmeans_layout(ue, cfg, gen, n_init=n_init, max_iter=max_iter)
        return _snap(centres, ue, cfg, gen)
    tx = np.full(cfg.n_aebs, cfg.tx_power_mean_w) if tx_power_w is None else _check_tx(tx_power_w, cfg)
    centres, _ = _kmeans_restarts(ue, cfg.n_aebs, gen, _check_positive_int("n_init", n_init),
                                  _check_positive_int("max_iter", max_iter))
    layouts = np.stack([_snap(c, ue, cfg, gen) for c in centres])
    metrics = physics.evaluate_deployment(layouts, ue, np.broadcast_to(tx, layouts.shape[:-1]), cfg)
    objective = qos.objective_value(metrics.energy_efficiency, metrics.rate_shortfall, cfg)
    return layouts[int(np.argmax(objective))]


def _snap(centres: np.ndarray, ue: np.ndarray, cfg: AeBSConfig, gen: np.random.Generator) -> np.ndarray:
    """Each centre (M, 2) moved onto its nearest UE, then nudged ``min_separation_m`` apart."""
    offset_m = centres[:, None] - ue[None]  # (M, U, 2)
    nearest = np.argmin(np.einsum("mui,mui->mu", offset_m, offset_m), axis=1)
    return _separate(ue[nearest], cfg, gen)
