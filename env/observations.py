"""The observations and the global state of docs/MODEL.md §6, from one config's index tables.

Every function broadcasts over leading copy dimensions, so :class:`env.simulator.AeBSSimulator` and
:class:`env.simulator.BatchedAeBSSimulator` run the same code (bit-identical by construction, tested); the simulator
calls them on its state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from env import physics, qos
from env.config import SITE_HINT_DIM, UE_HISTOGRAM_BINS, AeBSConfig


@dataclass(frozen=True)
class Tables:
    """Index arrays and constants of one config, shared by :class:`AeBSSimulator` and :class:`BatchedAeBSSimulator`
    (every function below broadcasts over leading copy dimensions, so both run the same code)."""

    obs_pos_idx: np.ndarray  #: (M, 2M) "paper": entry (i, 2k + c) is coordinate c of the k-th slot of agent i
    obs_vis_idx: np.ndarray  #: (M, 2M) flat "i sees j" index of that entry
    bits_idx: np.ndarray  #: (M, M - 1) flat index of the visibility bits
    not_diag: np.ndarray  #: (M, M) bool
    diag_close: int  #: diagonal entries of "distance < d_min" (M unless d_min == 0), subtracted from the count
    self_inf: np.ndarray  #: (M, M) inf on the diagonal: pushes self last when sorting neighbours ("local")
    ring_edges_sq_m2: tuple[float, ...]  #: squared outer radii of the sensing rings
    per_aebs_cells: int  #: sectors x (rings + the spill ring beyond sensing_range_m)
    hover_power_w: float
    cell_bases: dict = field(default_factory=dict)  #: lead shape -> (..., M, 1) first bin of each (copy, AeBS)

    def cell_base(self, lead: tuple[int, ...]) -> np.ndarray:
        """(*lead, M, 1) intp: the first of each (copy, AeBS)'s ``per_aebs_cells`` bins in one bincount."""
        base = self.cell_bases.get(lead)
        if base is None:
            n = self.not_diag.shape[0] * math.prod(lead)
            base = self.cell_bases[lead] = (np.arange(n, dtype=np.intp) * self.per_aebs_cells).reshape(
                lead + (-1, 1))
        return base


def tables_of(config: AeBSConfig) -> Tables:
    m = config.n_aebs
    # Observation slot order per agent: self first, then the others in ascending index (self skipped).
    others = np.array([[j for j in range(m) if j != i] for i in range(m)], dtype=np.intp).reshape(m, m - 1)
    order = np.concatenate([np.arange(m)[:, None], others], axis=1)  # (M, M)
    rows = np.arange(m)[:, None]
    diag = np.eye(m, dtype=bool)
    return Tables(
        obs_pos_idx=(2 * order[:, :, None] + np.arange(2)).reshape(m, 2 * m),
        obs_vis_idx=np.repeat(rows * m + order, 2, axis=1),
        bits_idx=rows * m + others,
        not_diag=~diag,
        diag_close=m if config.min_separation_m > 0.0 else 0,
        self_inf=np.where(diag, np.inf, 0.0),
        ring_edges_sq_m2=tuple(edge * edge for edge in config.sensing_ring_edges_m),
        per_aebs_cells=config.sensing_sectors * (config.sensing_rings + 1),
        hover_power_w=float(physics.propulsion_power(0.0, config)),
    )


def offset_bincount(index: np.ndarray, n_bins: int, weights: np.ndarray | None = None) -> np.ndarray:
    """``np.bincount`` of the last axis of ``index`` (..., K) into (..., n_bins), all copies in one call."""
    lead = index.shape[:-1]
    if not lead:
        return np.bincount(index, weights=weights, minlength=n_bins)
    n = int(np.prod(lead))
    flat = index.reshape(n, -1) + (np.arange(n) * n_bins)[:, None]
    w = None if weights is None else weights.reshape(n, -1).ravel()
    return np.bincount(flat.ravel(), weights=w, minlength=n * n_bins).reshape(lead + (n_bins,))


def sectors(cfg: AeBSConfig, pairs: physics.PairArrays) -> np.ndarray:
    """(..., M, U) uint8 sector of each UE seen from each AeBS: [k 2pi/S, (k+1) 2pi/S) counter-clockwise from +x; a
    UE right under the AeBS falls in sector 0.

    For S in (1, 2, 4, 8) every boundary is an axis or a diagonal, so the sector is read off exactly from the signs
    of dx, dy and from |dy| >= |dx| (as dy^2 >= dx^2): a dozen cheap passes instead of arctan2 and its float
    fix-ups, several times the cost. Other S: arctan2.
    """
    n_sectors = cfg.sensing_sectors
    dx, dy = pairs.dx_m, pairs.dy_m
    if 8 % n_sectors:
        # Adding 2pi to the negative angles is what `% 2pi` does there (the same bits), at a fraction of the cost of
        # the float modulo; atan2(0, 0) = 0 puts a UE under the AeBS in sector 0.
        angle = np.arctan2(dy, dx)
        np.add(angle, 2.0 * np.pi, out=angle, where=angle < 0.0)
        angle *= n_sectors / (2.0 * np.pi)
        return np.minimum(angle.astype(np.intp), n_sectors - 1).astype(np.uint8)
    y_neg, y_pos, x_nonneg = dy < 0.0, dy > 0.0, dx >= 0.0
    # lower half [pi, 2pi): below the x axis, or on it left of the AeBS
    lower = y_neg | ~(y_pos | x_nonneg)
    sector = lower.view(np.uint8) * np.uint8(n_sectors // 2) if n_sectors > 1 else np.zeros(dx.shape, np.uint8)
    if n_sectors >= 4:
        # quadrants 1 and 3, [pi/2, pi) and [3pi/2, 2pi): x <= 0 < y, or y < 0 <= x
        odd = (y_pos & (dx <= 0.0)) | (y_neg & x_nonneg)
        sector += odd.view(np.uint8) * np.uint8(n_sectors // 4)
        if n_sectors == 8:
            # the second half of a quadrant: |y| >= |x| in quadrants 0 and 2 (not the UE under the AeBS, x = y = 0),
            # |x| >= |y| in 1 and 3
            dx2, dy2 = pairs.dx2_m2, pairs.dy2_m2
            second = (odd & (dx2 >= dy2)) | (~odd & (dy2 >= dx2) & (dx != 0.0))
            sector += second.view(np.uint8)
    return sector


def ue_cell_counts(cfg: AeBSConfig, tables: Tables, pairs: physics.PairArrays) -> np.ndarray:
    """(..., M, S * R) int: the UEs of each sensing cell (cell = ring * S + sector) of each AeBS, from ``pairs``
    before the physics reuses its squares as scratch (:class:`env.physics.PairArrays`).

    Ring k holds (edge_{k-1}, edge_k]: the number of edges below the distance, by R comparisons of the squared
    distance (much cheaper than a search per UE for these few edges; uint8 sums of the bool masks avoid numpy's slow
    bool-to-int casting loop). UEs beyond sensing_range_m (ring == R) fall into an extra ring of spill cells, dropped.
    """
    n_sectors = cfg.sensing_sectors
    lead = pairs.r2_m2.shape[:-2]
    per_aebs = tables.per_aebs_cells
    small = np.uint8 if per_aebs <= 256 else np.uint16  # R * S reaches 1024 at the bounds
    cell = np.asarray(sectors(cfg, pairs), dtype=small)
    for edge_sq in tables.ring_edges_sq_m2:
        cell += (pairs.r2_m2 > edge_sq).view(np.uint8) * small(n_sectors)
    index = np.add(tables.cell_base(lead), cell)  # each (copy, AeBS) its own block of bins: one bincount for all
    counts = np.bincount(index.ravel(), minlength=math.prod(lead) * cfg.n_aebs * per_aebs)
    return counts.reshape(lead + (cfg.n_aebs, per_aebs))[..., : n_sectors * cfg.sensing_rings]


def local_observations(
    cfg: AeBSConfig, tables: Tables, aebs_xy: np.ndarray, ue_counts: np.ndarray, dist_m: np.ndarray,
    metrics: physics.DeploymentMetrics, pos: np.ndarray, out: np.ndarray,
) -> None:
    """The "local" mode (docs/DESIGN.md), per agent i, all from what AeBS i can sense or knows of itself, written
    into ``out`` (..., M, obs_dim):

    own (x, y) / area; UE counts in sectors x rings within ``sensing_range_m`` (inclusive) divided by N_UE / M;
    own N_m / (N_UE / M); own served rate / (capacity / M); then the M - 1 other AeBSs sorted by distance
    (ties by index) as (dx, dy) / obs_range_m and a presence bit, zeros where farther than ``obs_range_m``.
    ``ue_counts``: :func:`ue_cell_counts` of these positions.
    """
    m = cfg.n_aebs
    lead = aebs_xy.shape[:-2]
    n_cells = cfg.sensing_rings * cfg.sensing_sectors
    ues_per_share = cfg.n_ues / m  # counts are relative to an equal share of the UEs
    out[..., :2] = pos.reshape(lead + (m, 2))
    np.divide(ue_counts, ues_per_share, out=out[..., 2 : 2 + n_cells])
    out[..., 2 + n_cells] = metrics.ues_per_aebs / ues_per_share
    capacity = np.asarray(metrics.capacity_bps, dtype=np.float64)
    rate = offset_bincount(metrics.association, m, weights=metrics.ue_rate_bps)
    scale = np.divide(m, capacity, out=np.zeros_like(capacity), where=capacity > 0.0)
    out[..., 3 + n_cells] = rate * scale[..., None]
    # neighbours nearest first; the stable sort keeps index order among equal distances
    order = np.argsort(dist_m + tables.self_inf, axis=-1, kind="stable")[..., : m - 1]  # (..., M, M - 1)
    n = math.prod(lead)
    rows = np.arange(n * m).reshape(lead + (m, 1))  # flat (copy, AeBS) index
    near_m = dist_m.reshape(-1)[rows * m + order]
    present = near_m <= cfg.obs_range_m
    weight = present / cfg.obs_range_m
    neighbour = order + (rows - rows % m)  # flat index of the neighbour's row
    neighbours = out[..., 4 + n_cells :].reshape(lead + (m, m - 1, 3))
    # per coordinate: gathering and broadcasting rows of 2 is several times slower than flat gathers
    for c in range(2):
        coord = np.ascontiguousarray(aebs_xy[..., c])
        np.multiply(coord.reshape(-1)[neighbour] - coord[..., None], weight, out=neighbours[..., c])
    neighbours[..., 2] = present


def site_hint_observations(cfg: AeBSConfig, aebs_xy: np.ndarray, site_xy: np.ndarray, out: np.ndarray) -> None:
    """The site hint (``cfg.site_hint``, docs/MODEL.md §6) of every agent into ``out`` (..., M, 4): the offset from
    its position to its site over the area (coarse, in [-1, 1]) and over ``max_step_m`` clipped to [-1, 1] (fine:
    within a step of the site it is the move that lands there, as an action)."""
    offset_m = site_xy - aebs_xy
    np.divide(offset_m, cfg.area_m, out=out[..., :2])
    np.clip(offset_m / cfg.max_step_m, -1.0, 1.0, out=out[..., 2:])


def state_parts(
    cfg: AeBSConfig, pos: np.ndarray, tx_power_w: np.ndarray, metrics: physics.DeploymentMetrics,
    histogram: np.ndarray,
) -> list[np.ndarray]:
    parts = [pos, tx_power_w / cfg.tx_power_mean_w, metrics.ues_per_aebs / cfg.n_ues]
    if cfg.objective == "ee_qos":  # what the objective penalises, where: the mixer sees who starves whom
        below = qos.below_min_per_aebs(metrics.association, metrics.ue_rate_bps, cfg.n_aebs, cfg.min_rate_bps)
        parts.append(below / cfg.n_ues)
    if cfg.resample_ues or cfg.obs_mode == "local":
        parts.append(histogram)
    return parts


def ue_histogram(cfg: AeBSConfig, ue_xy: np.ndarray) -> np.ndarray:
    edges = np.linspace(0.0, cfg.area_m, UE_HISTOGRAM_BINS + 1)
    hist, _, _ = np.histogram2d(ue_xy[:, 0], ue_xy[:, 1], bins=(edges, edges))
    return (hist / cfg.n_ues).ravel()


def agent_observation_bounds(cfg: AeBSConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 bounds of one agent's observation, for the observation spaces."""
    dim = cfg.agent_obs_dim
    if cfg.obs_mode != "local":
        return np.zeros(dim, dtype=np.float32), np.ones(dim, dtype=np.float32)
    m = cfg.n_aebs
    n_cells = cfg.sensing_sectors * cfg.sensing_rings
    # a count, the load and the rate share are each at most all UEs (all capacity) against an equal share: M
    hint = SITE_HINT_DIM if cfg.site_hint != "none" else 0
    low = np.concatenate([np.zeros(2 + n_cells + 2), np.tile([-1.0, -1.0, 0.0], m - 1), np.full(hint, -1.0)])
    high = np.concatenate([np.ones(2), np.full(n_cells + 2, float(m)), np.ones(3 * (m - 1)), np.ones(hint)])
    return low.astype(np.float32), high.astype(np.float32)
