"""The Dec-POMDP dynamics of docs/MODEL.md §6, shared by the PettingZoo and the Gymnasium front ends.

One :class:`AeBSSimulator` holds the state of one episode (AeBS positions, transmit powers, UE layout) and
advances it by one Δt step: move with clipping, resolve collisions (C4), evaluate Eqs. (1)–(12), build the
observations, the global state and the shared reward. :class:`BatchedAeBSSimulator` does the same for n copies at
once (the training env of ``env.vec_env``).

Over 400 lines on purpose: the single and the batched simulator run the same step functions over leading copy
dimensions, which keeps them bit-identical by construction (tested); split apart they would be two copies of §6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from env import physics, qos
from env.config import UE_HISTOGRAM_BINS, AeBSConfig
from env.sampling import (
    check_ue_layout,
    pairwise_distance_m,
    sample_separated_positions,
    sample_tx_power,
    sample_ues,
)


@dataclass(frozen=True)
class StepOutcome:
    """What one step produced besides the new state."""

    reward: float
    metrics: physics.DeploymentMetrics
    collisions: int  #: attempted colliding pairs (before reverting)
    speed_mps: np.ndarray  #: (M,) realised horizontal speed
    clipped_m: float  #: total distance cut off by the area boundary


@dataclass(frozen=True)
class _Tables:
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


def _tables(config: AeBSConfig) -> _Tables:
    m = config.n_aebs
    # Observation slot order per agent: self first, then the others in ascending index (self skipped).
    others = np.array([[j for j in range(m) if j != i] for i in range(m)], dtype=np.intp).reshape(m, m - 1)
    order = np.concatenate([np.arange(m)[:, None], others], axis=1)  # (M, M)
    rows = np.arange(m)[:, None]
    diag = np.eye(m, dtype=bool)
    return _Tables(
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


def _move(
    previous: np.ndarray, actions: np.ndarray, cfg: AeBSConfig, tables: _Tables
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Move (..., M, 2) positions by ``actions`` in [-1, 1]: clip to the area, then C4.

    Returns (new positions, their pairwise distances (..., M, M), attempted colliding pairs (...) int, distance cut
    off by the boundary (...) m, 0 unless ``boundary_penalty``).
    """
    target = previous + cfg.max_step_m * actions
    proposed = np.maximum(target, 0.0)  # clip to the area (C1, C2); two ufuncs are cheaper than np.clip
    np.minimum(proposed, cfg.area_m, out=proposed)
    if cfg.boundary_penalty:
        clipped_m = np.sqrt(((target - proposed) ** 2).sum(axis=-1)).sum(axis=-1)
    else:
        clipped_m = np.zeros(previous.shape[:-2])

    dist = pairwise_distance_m(proposed)
    close = dist < cfg.min_separation_m
    collisions = (np.count_nonzero(close, axis=(-2, -1)) - tables.diag_close) // 2  # attempted pairs
    if np.any(collisions):
        # C4: colliding AeBSs fall back to where they were; repeat, since a fallback can hit a newcomer.
        # Terminates because the previous configuration was collision-free (and stops if nothing changes,
        # should a caller have placed the AeBSs too close by hand). Over copies: a copy without offenders, or
        # whose revert changes nothing, is left as it is, so each copy ends where it would alone.
        close &= tables.not_diag
        while True:
            offenders = close.any(axis=-1)
            if not offenders.any():
                break
            reverted = np.where(offenders[..., None], previous, proposed)
            if np.array_equal(reverted, proposed):
                break
            proposed = reverted
            dist = pairwise_distance_m(proposed)
            close = (dist < cfg.min_separation_m) & tables.not_diag
    return proposed, dist, collisions, clipped_m


def _speed_mps(previous: np.ndarray, proposed: np.ndarray, cfg: AeBSConfig) -> np.ndarray:
    displacement = proposed - previous
    displacement *= displacement
    speed_mps = np.sqrt(np.add.reduce(displacement, axis=-1))
    if cfg.dt_s != 1.0:
        speed_mps /= cfg.dt_s
    return speed_mps


def _offset_bincount(index: np.ndarray, n_bins: int, weights: np.ndarray | None = None) -> np.ndarray:
    """``np.bincount`` of the last axis of ``index`` (..., K) into (..., n_bins), all copies in one call."""
    lead = index.shape[:-1]
    if not lead:
        return np.bincount(index, weights=weights, minlength=n_bins)
    n = int(np.prod(lead))
    flat = index.reshape(n, -1) + (np.arange(n) * n_bins)[:, None]
    w = None if weights is None else weights.reshape(n, -1).ravel()
    return np.bincount(flat.ravel(), weights=w, minlength=n * n_bins).reshape(lead + (n_bins,))


def _agent_observations(
    cfg: AeBSConfig, tables: _Tables, sim: AeBSSimulator | BatchedAeBSSimulator, pos: np.ndarray, out: np.ndarray
) -> None:
    """Write the (..., M, obs_dim) observations of ``sim``'s present state into ``out`` (any float dtype: computed
    in float64, rounded once on writing); ``pos`` (..., 2M) are the flattened positions / area."""
    assert sim.metrics is not None, "call reset() first"
    if cfg.obs_mode == "local":
        _local_observations(cfg, tables, sim.aebs_xy, _current_ue_counts(sim), sim._dist_m, sim.metrics, pos, out)
        return
    lead = sim.aebs_xy.shape[:-2]
    m = cfg.n_aebs
    visible = (sim._dist_m <= cfg.obs_range_m).reshape(lead + (m * m,))  # entry i * M + j = "i sees j"
    out[..., : 2 * m] = np.where(visible[..., tables.obs_vis_idx], pos[..., tables.obs_pos_idx], 0.0)
    if cfg.obs_visibility_bits:
        out[..., 2 * m :] = visible[..., tables.bits_idx]


def _joint_observation(sim: AeBSSimulator | BatchedAeBSSimulator) -> np.ndarray:
    """(..., M * obs_dim + state_dim) float32 ``[o_0, ..., o_{M-1}, s]`` of either simulator, each part written
    into its slice of the result."""
    assert sim.metrics is not None, "call reset() first"
    cfg = sim.config
    lead = sim.aebs_xy.shape[:-2]
    m, dim = cfg.n_aebs, cfg.agent_obs_dim
    pos = (sim.aebs_xy / cfg.area_m).reshape(lead + (2 * m,))
    out = np.empty(lead + (m * dim + cfg.state_dim,), dtype=np.float32)
    _agent_observations(cfg, sim._tables, sim, pos, out[..., : m * dim].reshape(lead + (m, dim)))
    start = m * dim
    for part in _state_parts(cfg, pos, sim.tx_power_w, sim.metrics, sim._ue_histogram):
        out[..., start : start + part.shape[-1]] = part
        start += part.shape[-1]
    return out


def _current_ue_counts(sim: AeBSSimulator | BatchedAeBSSimulator) -> np.ndarray:
    """The local observation's UE counts (:func:`_ue_cell_counts`) of ``sim``'s present positions: those of the last
    step if they are still of its positions (after a step they are: the observation is of the positions the physics
    evaluated), else fresh ones from fresh (AeBS, UE) arrays, both kept for the next call."""
    pairs = sim._pairs
    if sim._ue_counts is None or pairs is None or pairs.aebs_xy is not sim.aebs_xy or pairs.ue_xy is not sim.ue_xy:
        pairs = sim._pairs = physics.pair_arrays(sim.aebs_xy, sim.ue_xy, reuse=pairs)
        sim._ue_counts = _ue_cell_counts(sim.config, sim._tables, pairs)
    return sim._ue_counts


def _sectors(cfg: AeBSConfig, pairs: physics.PairArrays) -> np.ndarray:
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


def _ue_cell_counts(cfg: AeBSConfig, tables: _Tables, pairs: physics.PairArrays) -> np.ndarray:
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
    cell = np.asarray(_sectors(cfg, pairs), dtype=small)
    for edge_sq in tables.ring_edges_sq_m2:
        cell += (pairs.r2_m2 > edge_sq).view(np.uint8) * small(n_sectors)
    index = np.add(tables.cell_base(lead), cell)  # each (copy, AeBS) its own block of bins: one bincount for all
    counts = np.bincount(index.ravel(), minlength=math.prod(lead) * cfg.n_aebs * per_aebs)
    return counts.reshape(lead + (cfg.n_aebs, per_aebs))[..., : n_sectors * cfg.sensing_rings]


def _local_observations(
    cfg: AeBSConfig, tables: _Tables, aebs_xy: np.ndarray, ue_counts: np.ndarray, dist_m: np.ndarray,
    metrics: physics.DeploymentMetrics, pos: np.ndarray, out: np.ndarray,
) -> None:
    """The "local" mode (docs/DESIGN.md), per agent i, all from what AeBS i can sense or knows of itself, written
    into ``out`` (..., M, obs_dim):

    own (x, y) / area; UE counts in sectors x rings within ``sensing_range_m`` (inclusive) divided by N_UE / M;
    own N_m / (N_UE / M); own served rate / (capacity / M); then the M - 1 other AeBSs sorted by distance
    (ties by index) as (dx, dy) / obs_range_m and a presence bit, zeros where farther than ``obs_range_m``.
    ``ue_counts``: :func:`_ue_cell_counts` of these positions.
    """
    m = cfg.n_aebs
    lead = aebs_xy.shape[:-2]
    n_cells = cfg.sensing_rings * cfg.sensing_sectors
    ues_per_share = cfg.n_ues / m  # counts are relative to an equal share of the UEs
    out[..., :2] = pos.reshape(lead + (m, 2))
    np.divide(ue_counts, ues_per_share, out=out[..., 2 : 2 + n_cells])
    out[..., 2 + n_cells] = metrics.ues_per_aebs / ues_per_share
    capacity = np.asarray(metrics.capacity_bps, dtype=np.float64)
    rate = _offset_bincount(metrics.association, m, weights=metrics.ue_rate_bps)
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


def _state_parts(
    cfg: AeBSConfig, pos: np.ndarray, tx_power_w: np.ndarray, metrics: physics.DeploymentMetrics,
    ue_histogram: np.ndarray,
) -> list[np.ndarray]:
    parts = [pos, tx_power_w / cfg.tx_power_mean_w, metrics.ues_per_aebs / cfg.n_ues]
    if cfg.objective == "ee_qos":  # what the objective penalises, where: the mixer sees who starves whom
        below = qos.below_min_per_aebs(metrics.association, metrics.ue_rate_bps, cfg.n_aebs, cfg.min_rate_bps)
        parts.append(below / cfg.n_ues)
    if cfg.resample_ues or cfg.obs_mode == "local":
        parts.append(ue_histogram)
    return parts


def _histogram(cfg: AeBSConfig, ue_xy: np.ndarray) -> np.ndarray:
    edges = np.linspace(0.0, cfg.area_m, UE_HISTOGRAM_BINS + 1)
    hist, _, _ = np.histogram2d(ue_xy[:, 0], ue_xy[:, 1], bins=(edges, edges))
    return (hist / cfg.n_ues).ravel()


def _reward(cfg: AeBSConfig, metrics: physics.DeploymentMetrics, collisions, clipped_m):
    if cfg.objective == "ee":
        reward = metrics.energy_efficiency * 1e-6 - cfg.collision_penalty * collisions
    else:
        objective = qos.objective_value(metrics.energy_efficiency, metrics.rate_shortfall, cfg)
        reward = objective * 1e-6 - cfg.collision_penalty * collisions
    if cfg.boundary_penalty:
        reward = reward - cfg.boundary_penalty * clipped_m / 100.0
    return reward


def _fixed_ues(config: AeBSConfig) -> np.ndarray:
    """The layout of ``config.ue_seed`` (read-only): what an episode deploys over without resampling or a given one."""
    ue = sample_ues(config, np.random.default_rng(config.ue_seed))
    ue.setflags(write=False)
    return ue


def _reset_draws(cfg: AeBSConfig, rng: np.random.Generator) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """What a reset draws from the episode's stream, in this order: UEs (if resampled), positions, powers."""
    drawn = sample_ues(cfg, rng) if cfg.resample_ues else None
    return drawn, sample_separated_positions(cfg, rng), sample_tx_power(cfg, rng)


class AeBSSimulator:
    """State and transition of the multi-AeBS deployment Dec-POMDP (docs/MODEL.md §6).

    Args:
        config: the scenario; the UE layout is drawn from ``config.ue_seed`` once (unless ``resample_ues``).
    """

    def __init__(self, config: AeBSConfig) -> None:
        if not isinstance(config, AeBSConfig):
            raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
        self.config = config
        m = config.n_aebs
        self._tables = _tables(config)
        self._hover_power_w = self._tables.hover_power_w
        self._fixed_ue_xy = _fixed_ues(config)
        self.ue_xy = self._fixed_ue_xy
        self._ue_histogram = _histogram(config, self.ue_xy)
        self.aebs_xy = np.zeros((m, 2))
        self.tx_power_w = np.full(m, config.tx_power_mean_w)
        self.t = 0
        self.metrics: physics.DeploymentMetrics | None = None
        self._dist_m = np.zeros((m, m))
        self._pairs: physics.PairArrays | None = None  #: of the last step (see _current_ue_counts)
        self._ue_counts: np.ndarray | None = None  #: the local observation's, of the last step

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator, ue_xy: np.ndarray | None = None) -> physics.DeploymentMetrics:
        """Start an episode: separated uniform positions, fresh transmit powers and the UE layout: ``ue_xy``
        (already checked by :func:`env.sampling.check_ue_layout`) if given, else a fresh draw if ``resample_ues``,
        else the fixed layout of ``ue_seed``.

        A given layout does not change what ``rng`` draws: with ``resample_ues`` the layout it replaces is still
        drawn (and dropped), so the initial positions and powers of a seed are the same with or without it.
        """
        cfg = self.config
        drawn, self.aebs_xy, self.tx_power_w = _reset_draws(cfg, rng)
        layout = ue_xy if ue_xy is not None else drawn if drawn is not None else self._fixed_ue_xy
        if layout is not self.ue_xy:
            self.ue_xy = layout
            self._ue_histogram = _histogram(cfg, layout)
        self.t = 0
        self._dist_m = pairwise_distance_m(self.aebs_xy)
        self.metrics = physics._evaluate(self.aebs_xy, self.ue_xy, self.tx_power_w, cfg, None)
        return self.metrics

    def step(self, actions: np.ndarray) -> StepOutcome:
        """Advance one Δt with ``actions`` (M, 2) in [-1, 1] (already validated and clipped by the caller)."""
        metrics, collisions, speed_mps, clipped_m = _advance(self, actions)
        collisions, clipped_m = int(collisions), float(clipped_m)
        reward = float(_reward(self.config, metrics, collisions, clipped_m))
        return StepOutcome(reward, metrics, collisions, speed_mps, clipped_m)

    @property
    def truncated(self) -> bool:
        return self.t >= self.config.max_steps

    # ------------------------------------------------------------------ observations
    def observations(self) -> np.ndarray:
        """(M, obs_dim) float32: own position then the others within ``obs_range_m`` (else 0), all / area."""
        pos = (self.aebs_xy / self.config.area_m).ravel()
        out = np.empty((self.config.n_aebs, self.config.agent_obs_dim), dtype=np.float32)
        _agent_observations(self.config, self._tables, self, pos, out)
        return out

    def agent_observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 bounds of one agent's observation, for the front ends' observation spaces."""
        return agent_observation_bounds(self.config)

    def state(self) -> np.ndarray:
        """Global state (state_dim,) float32: positions / area, P_m / P_mean, N_m / N_UE (+ UE histogram)."""
        return np.concatenate(self._state_parts()).astype(np.float32)

    def joint_observation(self) -> np.ndarray:
        """``[o_0, ..., o_{M-1}, s]`` (float32): :meth:`observations` flattened, then :meth:`state`, in one pass."""
        return _joint_observation(self)

    def _state_parts(self, pos: np.ndarray | None = None) -> list[np.ndarray]:
        assert self.metrics is not None, "call reset() first"
        if pos is None:
            pos = (self.aebs_xy / self.config.area_m).ravel()
        return _state_parts(self.config, pos, self.tx_power_w, self.metrics, self._ue_histogram)

    def info(self, outcome: StepOutcome | None = None) -> dict[str, float]:
        """The per-step diagnostics of docs/MODEL.md §6/§8 (identical for every agent)."""
        m = self.metrics
        assert m is not None, "call reset() first"
        capacity_bps = float(m.capacity_bps)
        power_w = float(m.total_power_w)
        hover_power_w = float(m.comm_power_w) + self.config.n_aebs * self._hover_power_w
        return {
            "capacity_mbps": capacity_bps * 1e-6,
            "power_w": power_w,
            "energy_j": power_w * self.config.dt_s,
            "ee_mbit_per_j": capacity_bps / power_w * 1e-6,
            "hover_ee_mbit_per_j": capacity_bps / hover_power_w * 1e-6,
            "comm_power_w": float(m.comm_power_w),
            "propulsion_power_w": float(m.propulsion_power_w),
            "coverage": float(m.coverage),
            "jain_index": float(m.jain_index),
            "median_rate_mbps": float(m.median_rate_bps) * 1e-6,
            "p5_rate_mbps": float(m.p5_rate_bps) * 1e-6,
            "rate_shortfall": float(m.rate_shortfall),
            "collisions": 0 if outcome is None else outcome.collisions,
            "mean_speed_mps": 0.0 if outcome is None else float(outcome.speed_mps.mean()),
            "step": self.t,
        }

    def _histogram(self, ue_xy: np.ndarray) -> np.ndarray:
        return _histogram(self.config, ue_xy)


@dataclass(frozen=True)
class BatchedStepOutcome:
    """What one step of :class:`BatchedAeBSSimulator` produced, one entry per copy."""

    reward: np.ndarray  #: (n,) float64
    collisions: np.ndarray  #: (n,) int, attempted colliding pairs (before reverting)
    speed_mps: np.ndarray  #: (n, M) realised horizontal speed
    clipped_m: np.ndarray  #: (n,) distance cut off by the area boundary


class BatchedAeBSSimulator:
    """``n_envs`` independent copies of :class:`AeBSSimulator`, advanced by one vectorized call per step.

    A step moves every copy, resolves C4, evaluates Eqs. (1)–(12) for all copies in one batched
    :func:`env.physics._evaluate` call and builds all observations at once; nothing loops over copies except a
    reset (each copy draws from its own generator, in the order :class:`AeBSSimulator` draws) and the info dicts.
    Copy c driven by generator g_c goes through exactly the states, observations, rewards and infos of an
    :class:`AeBSSimulator` driven by g_c (tested bit for bit).

    Args:
        config: the scenario (shared by all copies).
        n_envs: number of copies (>= 1).
    """

    def __init__(self, config: AeBSConfig, n_envs: int) -> None:
        if not isinstance(config, AeBSConfig):
            raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
        self.config = config
        self.n_envs = n = int(n_envs)
        m = config.n_aebs
        self._tables = _tables(config)
        self._fixed_ue_xy = _fixed_ues(config)
        fixed_histogram = _histogram(config, self._fixed_ue_xy)
        self.ue_xy = np.repeat(self._fixed_ue_xy[None], n, axis=0)  #: (n, U, 2) m
        self._ue_histogram = np.repeat(fixed_histogram[None], n, axis=0)
        self._fixed_histogram = fixed_histogram
        self.aebs_xy = np.zeros((n, m, 2))  #: (n, M, 2) m
        self.tx_power_w = np.full((n, m), config.tx_power_mean_w)  #: (n, M) W
        self.t = np.zeros(n, dtype=np.int64)  #: (n,) steps taken in the current episode
        self.metrics: physics.DeploymentMetrics | None = None
        self._dist_m = np.zeros((n, m, m))
        self._pairs: physics.PairArrays | None = None  #: of the last step (see _current_ue_counts)
        self._ue_counts: np.ndarray | None = None  #: the local observation's, of the last step

    def reset(
        self,
        indices: np.ndarray,
        rngs: list[np.random.Generator],
        ue_xys: list[np.ndarray | None] | None = None,
    ) -> None:
        """Start a new episode in the copies ``indices``, copy ``indices[k]`` drawing from ``rngs[k]`` (and
        deploying over ``ue_xys[k]`` when given, checked by :func:`env.sampling.check_ue_layout`), as
        :meth:`AeBSSimulator.reset` does. The first reset must cover every copy."""
        cfg = self.config
        idx = np.asarray(indices, dtype=np.intp).reshape(-1)
        if self.metrics is None and not np.array_equal(np.sort(idx), np.arange(self.n_envs)):
            raise RuntimeError("the first reset must reset every copy")
        given = [None] * idx.size if ue_xys is None else ue_xys
        for i, rng, ue in zip(idx.tolist(), rngs, given, strict=True):
            drawn, self.aebs_xy[i], self.tx_power_w[i] = _reset_draws(cfg, rng)
            layout = ue if ue is not None else drawn
            if layout is not None:
                self.ue_xy[i] = layout
                self._ue_histogram[i] = _histogram(cfg, layout)
            else:  # the fixed layout (again, after an episode over a given one)
                self.ue_xy[i] = self._fixed_ue_xy
                self._ue_histogram[i] = self._fixed_histogram
        self.t[idx] = 0
        if self._pairs is not None:  # the positions changed in place: the next observation recomputes the pairs
            self._pairs.aebs_xy = None
        self._dist_m[idx] = pairwise_distance_m(self.aebs_xy[idx])
        fresh = physics._evaluate(self.aebs_xy[idx], self.ue_xy[idx], self.tx_power_w[idx], cfg, None)
        if self.metrics is None or idx.size == self.n_envs:
            order = np.argsort(idx)
            self.metrics = physics.DeploymentMetrics(
                **{f: np.array(np.asarray(getattr(fresh, f))[order]) for f in _METRIC_FIELDS}
            )
        else:
            for f in _METRIC_FIELDS:
                getattr(self.metrics, f)[idx] = getattr(fresh, f)

    def step(self, actions: np.ndarray) -> BatchedStepOutcome:
        """Advance every copy one Δt with ``actions`` (n, M, 2) in [-1, 1] (already validated and clipped)."""
        metrics, collisions, speed_mps, clipped_m = _advance(self, actions)
        return BatchedStepOutcome(_reward(self.config, metrics, collisions, clipped_m), collisions, speed_mps, clipped_m)

    @property
    def truncated(self) -> np.ndarray:
        """(n,) bool: the copies whose episode reached ``max_steps``."""
        return self.t >= self.config.max_steps

    def joint_observation(self) -> np.ndarray:
        """(n, M * obs_dim + state_dim) float32: each copy's :meth:`AeBSSimulator.joint_observation`."""
        return _joint_observation(self)

    def infos(self, outcome: BatchedStepOutcome | None = None) -> list[dict[str, float]]:
        """Each copy's :meth:`AeBSSimulator.info` (the same keys and values)."""
        m = self.metrics
        assert m is not None, "call reset() first"
        cfg = self.config
        capacity_bps, power_w = m.capacity_bps, m.total_power_w
        hover_power_w = m.comm_power_w + cfg.n_aebs * self._tables.hover_power_w
        zeros = np.zeros(self.n_envs)
        columns = {
            "capacity_mbps": capacity_bps * 1e-6,
            "power_w": power_w,
            "energy_j": power_w * cfg.dt_s,
            "ee_mbit_per_j": capacity_bps / power_w * 1e-6,
            "hover_ee_mbit_per_j": capacity_bps / hover_power_w * 1e-6,
            "comm_power_w": m.comm_power_w,
            "propulsion_power_w": m.propulsion_power_w,
            "coverage": m.coverage,
            "jain_index": m.jain_index,
            "median_rate_mbps": m.median_rate_bps * 1e-6,
            "p5_rate_mbps": m.p5_rate_bps * 1e-6,
            "rate_shortfall": m.rate_shortfall,
            "collisions": np.zeros(self.n_envs, dtype=np.int64) if outcome is None else outcome.collisions,
            "mean_speed_mps": zeros if outcome is None else outcome.speed_mps.mean(axis=-1),
            "step": self.t,
        }
        keys = list(columns)
        return [dict(zip(keys, row)) for row in zip(*(np.asarray(v).tolist() for v in columns.values()))]


_METRIC_FIELDS = tuple(f.name for f in fields(physics.DeploymentMetrics))


def agent_observation_bounds(cfg: AeBSConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 bounds of one agent's observation, for the observation spaces."""
    dim = cfg.agent_obs_dim
    if cfg.obs_mode != "local":
        return np.zeros(dim, dtype=np.float32), np.ones(dim, dtype=np.float32)
    m = cfg.n_aebs
    n_cells = cfg.sensing_sectors * cfg.sensing_rings
    # a count, the load and the rate share are each at most all UEs (all capacity) against an equal share: M
    low = np.concatenate([np.zeros(2 + n_cells + 2), np.tile([-1.0, -1.0, 0.0], m - 1)])
    high = np.concatenate([np.ones(2), np.full(n_cells + 2, float(m)), np.ones(3 * (m - 1))])
    return low.astype(np.float32), high.astype(np.float32)


def reset_ue_layout(config: AeBSConfig, options: object) -> np.ndarray | None:
    """The UE layout asked for by ``reset(options=...)`` (checked, a copy), or None to use the config's rule.

    ``options`` is None or a dict; ``{"ue_xy": array}`` deploys over that (n_ues, 2) layout in m for this episode.
    Other keys are ignored, as Gymnasium and PettingZoo envs do (PettingZoo's ``parallel_api_test`` resets with
    options of its own).
    """
    if options is None:
        return None
    if not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    ue_xy = options.get("ue_xy")
    return None if ue_xy is None else check_ue_layout(config, ue_xy, name='options["ue_xy"]')


def _advance(sim: AeBSSimulator | BatchedAeBSSimulator, actions: np.ndarray) -> tuple[
        physics.DeploymentMetrics, Any, np.ndarray, Any]:
    """One Δt of §6 for either simulator (leading copy dimensions or none): move with C4, evaluate at the realised
    speed, store the new state; returns (metrics, collisions, speed_mps, clipped_m)."""
    cfg = sim.config
    previous = sim.aebs_xy
    proposed, dist, collisions, clipped_m = _move(previous, actions, cfg, sim._tables)
    speed_mps = _speed_mps(previous, proposed, cfg)
    # the (AeBS, UE) offsets and distances of the new positions, once for the physics and the local observation;
    # the observation's UE counts first, while its arrays are fresh (the physics then reuses some as scratch)
    pairs = physics.pair_arrays(proposed, sim.ue_xy, reuse=sim._pairs)
    sim._ue_counts = _ue_cell_counts(cfg, sim._tables, pairs) if cfg.obs_mode == "local" else None
    metrics = physics._evaluate(proposed, sim.ue_xy, sim.tx_power_w, cfg, speed_mps, pairs)
    sim.aebs_xy, sim._dist_m, sim.metrics, sim._pairs = proposed, dist, metrics, pairs
    sim.t += 1
    return metrics, collisions, speed_mps, clipped_m


def validate_actions(actions: object, n_aebs: int, name: str = "actions") -> np.ndarray:
    """(M, 2) float64 actions from ``actions`` of shape (M, 2) or (2M,): NaN/inf or a wrong shape raise ValueError.

    Finite values outside [-1, 1] are clipped to the action space, as SB3 does for its own Box actions.
    """
    try:
        raw = actions if isinstance(actions, np.ndarray) else np.asarray(actions)
        if raw.dtype.kind == "c":  # the float cast would drop the imaginary part with only a warning
            raise ValueError(f"{name} must be real numbers, got complex values ({raw.dtype})")
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        if "complex" in str(exc):
            raise ValueError(f"{name} must be real numbers, got complex values") from None
        raise ValueError(f"{name} must be numeric, got {type(actions).__name__}") from exc
    if arr.shape == (2 * n_aebs,):
        arr = arr.reshape(n_aebs, 2)
    elif arr.shape != (n_aebs, 2):
        raise ValueError(f"{name} must have shape ({2 * n_aebs},) or ({n_aebs}, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    clipped = np.maximum(arr, -1.0)  # == np.clip(arr, -1, 1) for finite values, and cheaper
    return np.minimum(clipped, 1.0, out=clipped)
