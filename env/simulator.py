"""The Dec-POMDP dynamics of docs/MODEL.md §6, shared by the PettingZoo and the Gymnasium front ends.

One :class:`AeBSSimulator` holds the state of one episode (AeBS positions, transmit powers, UE layout) and
advances it by one Δt step: move with clipping, resolve collisions (C4), evaluate Eqs. (1)–(12), build the
observations, the global state and the shared reward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env import physics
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
        # Observation slot order per agent: self first, then the others in ascending index (self skipped).
        others = np.array([[j for j in range(m) if j != i] for i in range(m)], dtype=np.intp).reshape(m, m - 1)
        order = np.concatenate([np.arange(m)[:, None], others], axis=1)  # (M, M)
        rows = np.arange(m)[:, None]
        # Flat gather indices of the observation (M, 2M): entry (i, 2k + c) is coordinate c of AeBS order[i, k],
        # shown if (i, order[i, k]) is within range; the visibility bits (M, M - 1) follow the same order.
        self._obs_pos_idx = (2 * order[:, :, None] + np.arange(2)).reshape(m, 2 * m)
        self._obs_vis_idx = np.repeat(rows * m + order, 2, axis=1)
        self._bits_idx = rows * m + others
        self._diag = np.eye(m, dtype=bool)
        # Diagonal entries of "distance < d_min" (0 < d_min unless d_min == 0), subtracted from the close count.
        self._diag_close = m if config.min_separation_m > 0.0 else 0
        self._hover_power_w = float(physics.propulsion_power(0.0, config))
        self._local = config.obs_mode == "local"
        if self._local:
            # "local" observation: neighbours sorted by distance; self is pushed last by an infinite diagonal
            self._self_inf = np.where(self._diag, np.inf, 0.0)
            self._ring_edges_m = np.array(config.sensing_ring_edges_m)
            self._ues_per_share = config.n_ues / m  # counts are relative to an equal share of the UEs
            self._rows = np.arange(m)[:, None]
            self._cell_base = self._rows * config.sensing_rings  # first ring cell of each AeBS
        #: the layout of config.ue_seed, what an episode without resampling or a given layout deploys over
        self._fixed_ue_xy = sample_ues(config, np.random.default_rng(config.ue_seed))
        self._fixed_ue_xy.setflags(write=False)
        self.ue_xy = self._fixed_ue_xy
        self._ue_histogram = self._histogram(self.ue_xy)
        self.aebs_xy = np.zeros((m, 2))
        self.tx_power_w = np.full(m, config.tx_power_mean_w)
        self.t = 0
        self.metrics: physics.DeploymentMetrics | None = None
        self._dist_m = np.zeros((m, m))

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator, ue_xy: np.ndarray | None = None) -> physics.DeploymentMetrics:
        """Start an episode: separated uniform positions, fresh transmit powers and the UE layout: ``ue_xy``
        (already checked by :func:`env.sampling.check_ue_layout`) if given, else a fresh draw if ``resample_ues``,
        else the fixed layout of ``ue_seed``.

        A given layout does not change what ``rng`` draws: with ``resample_ues`` the layout it replaces is still
        drawn (and dropped), so the initial positions and powers of a seed are the same with or without it.
        """
        cfg = self.config
        drawn = sample_ues(cfg, rng) if cfg.resample_ues else None
        layout = ue_xy if ue_xy is not None else drawn if drawn is not None else self._fixed_ue_xy
        if layout is not self.ue_xy:
            self.ue_xy = layout
            self._ue_histogram = self._histogram(layout)
        self.aebs_xy = sample_separated_positions(cfg, rng)
        self.tx_power_w = sample_tx_power(cfg, rng)
        self.t = 0
        self._dist_m = pairwise_distance_m(self.aebs_xy)
        self.metrics = physics._evaluate(self.aebs_xy, self.ue_xy, self.tx_power_w, cfg, None)
        return self.metrics

    def step(self, actions: np.ndarray) -> StepOutcome:
        """Advance one Δt with ``actions`` (M, 2) in [-1, 1] (already validated and clipped by the caller)."""
        cfg = self.config
        previous = self.aebs_xy
        target = previous + cfg.max_step_m * actions
        proposed = np.maximum(target, 0.0)  # clip to the area (C1, C2); two ufuncs are cheaper than np.clip
        np.minimum(proposed, cfg.area_m, out=proposed)
        clipped_m = float(np.sqrt(((target - proposed) ** 2).sum(axis=-1)).sum()) if cfg.boundary_penalty else 0.0

        dist = pairwise_distance_m(proposed)
        close = dist < cfg.min_separation_m
        collisions = (np.count_nonzero(close) - self._diag_close) // 2  # attempted pairs
        if collisions:
            # C4: colliding AeBSs fall back to where they were; repeat, since a fallback can hit a newcomer.
            # Terminates because the previous configuration was collision-free (and stops if nothing changes,
            # should a caller have placed the AeBSs too close by hand).
            close &= ~self._diag
            while True:
                offenders = close.any(axis=1)
                if not offenders.any():
                    break
                reverted = np.where(offenders[:, None], previous, proposed)
                if np.array_equal(reverted, proposed):
                    break
                proposed = reverted
                dist = pairwise_distance_m(proposed)
                close = (dist < cfg.min_separation_m) & ~self._diag

        displacement = proposed - previous
        displacement *= displacement
        speed_mps = np.sqrt(np.add.reduce(displacement, axis=-1))
        if cfg.dt_s != 1.0:
            speed_mps /= cfg.dt_s
        metrics = physics._evaluate(proposed, self.ue_xy, self.tx_power_w, cfg, speed_mps)
        self.aebs_xy = proposed
        self._dist_m = dist
        self.metrics = metrics
        self.t += 1
        reward = float(metrics.energy_efficiency) * 1e-6 - cfg.collision_penalty * collisions
        if cfg.boundary_penalty:
            reward -= cfg.boundary_penalty * clipped_m / 100.0
        return StepOutcome(reward, metrics, collisions, speed_mps, clipped_m)

    @property
    def truncated(self) -> bool:
        return self.t >= self.config.max_steps

    # ------------------------------------------------------------------ observations
    def observations(self) -> np.ndarray:
        """(M, obs_dim) float32: own position then the others within ``obs_range_m`` (else 0), all / area."""
        pos = (self.aebs_xy / self.config.area_m).ravel()
        return self._agent_observations(pos).astype(np.float32)

    def _agent_observations(self, pos: np.ndarray) -> np.ndarray:
        """(M, obs_dim) float64 observations from the flattened positions / area ``pos`` (2M,)."""
        cfg = self.config
        if self._local:
            return self._local_observations(pos)
        visible = (self._dist_m <= cfg.obs_range_m).ravel()  # (M * M,): entry i * M + j = "i sees j"
        obs = np.where(visible[self._obs_vis_idx], pos[self._obs_pos_idx], 0.0)
        if cfg.obs_visibility_bits:
            obs = np.concatenate([obs, visible[self._bits_idx]], axis=1)
        return obs

    def _local_observations(self, pos: np.ndarray) -> np.ndarray:
        """The "local" mode (docs/DESIGN.md), per agent i, all from what AeBS i can sense or knows of itself:

        own (x, y) / area; UE counts in sectors x rings within ``sensing_range_m`` (inclusive) divided by N_UE / M;
        own N_m / (N_UE / M); own served rate / (capacity / M); then the M - 1 other AeBSs sorted by distance
        (ties by index) as (dx, dy) / obs_range_m and a presence bit, zeros where farther than ``obs_range_m``.
        """
        cfg = self.config
        m = cfg.n_aebs
        n_sectors, n_rings = cfg.sensing_sectors, cfg.sensing_rings
        rel = self.ue_xy[None, :, :] - self.aebs_xy[:, None, :]  # (M, U, 2)
        dist = np.sqrt(np.einsum("mud,mud->mu", rel, rel))
        # sector of each UE: [k * 2pi/S, (k+1) * 2pi/S) counter-clockwise from +x; a UE right under the AeBS
        # (atan2(0, 0) = 0) falls in sector 0 and ring 0
        angle = np.arctan2(rel[..., 1], rel[..., 0]) % (2.0 * np.pi)
        sector = np.minimum((angle * (n_sectors / (2.0 * np.pi))).astype(np.intp), n_sectors - 1)
        ring = np.searchsorted(self._ring_edges_m, dist, side="left")  # ring k holds (edge_{k-1}, edge_k]
        sensed = ring < n_rings  # dist <= sensing_range_m
        cell = (self._cell_base + ring) * n_sectors + sector
        counts = np.bincount(cell[sensed], minlength=m * n_rings * n_sectors).reshape(m, n_rings * n_sectors)
        metrics = self.metrics
        assert metrics is not None, "call reset() first"
        load = metrics.ues_per_aebs / self._ues_per_share
        capacity = float(metrics.capacity_bps)
        rate = np.bincount(metrics.association, weights=metrics.ue_rate_bps, minlength=m)
        rate_share = rate * (m / capacity) if capacity > 0.0 else np.zeros(m)
        # neighbours nearest first; the stable sort keeps index order among equal distances
        order = np.argsort(self._dist_m + self._self_inf, axis=1, kind="stable")[:, : m - 1]  # (M, M - 1)
        near_m = self._dist_m[self._rows, order]
        present = near_m <= cfg.obs_range_m
        offsets = (self.aebs_xy[order] - self.aebs_xy[:, None, :]) * (present[..., None] / cfg.obs_range_m)
        neighbours = np.concatenate([offsets, present[..., None]], axis=-1).reshape(m, 3 * (m - 1))
        return np.concatenate(
            [pos.reshape(m, 2), counts / self._ues_per_share, load[:, None], rate_share[:, None], neighbours], axis=1
        )

    def agent_observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 bounds of one agent's observation, for the front ends' observation spaces."""
        cfg = self.config
        dim = cfg.agent_obs_dim
        if not self._local:
            return np.zeros(dim, dtype=np.float32), np.ones(dim, dtype=np.float32)
        m = cfg.n_aebs
        n_cells = cfg.sensing_sectors * cfg.sensing_rings
        # a count, the load and the rate share are each at most all UEs (all capacity) against an equal share: M
        low = np.concatenate([np.zeros(2 + n_cells + 2), np.tile([-1.0, -1.0, 0.0], m - 1)])
        high = np.concatenate([np.ones(2), np.full(n_cells + 2, float(m)), np.ones(3 * (m - 1))])
        return low.astype(np.float32), high.astype(np.float32)

    def state(self) -> np.ndarray:
        """Global state (state_dim,) float32: positions / area, P_m / P_mean, N_m / N_UE (+ UE histogram)."""
        return np.concatenate(self._state_parts()).astype(np.float32)

    def joint_observation(self) -> np.ndarray:
        """``[o_0, ..., o_{M-1}, s]`` (float32): :meth:`observations` flattened, then :meth:`state`, in one pass."""
        pos = (self.aebs_xy / self.config.area_m).ravel()
        return np.concatenate([self._agent_observations(pos).ravel()] + self._state_parts(pos)).astype(np.float32)

    def _state_parts(self, pos: np.ndarray | None = None) -> list[np.ndarray]:
        cfg = self.config
        assert self.metrics is not None, "call reset() first"
        parts = [
            (self.aebs_xy / cfg.area_m).ravel() if pos is None else pos,
            self.tx_power_w / cfg.tx_power_mean_w,
            self.metrics.ues_per_aebs / cfg.n_ues,
        ]
        if cfg.resample_ues or self._local:
            parts.append(self._ue_histogram)
        return parts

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
            "collisions": 0 if outcome is None else outcome.collisions,
            "mean_speed_mps": 0.0 if outcome is None else float(outcome.speed_mps.mean()),
            "step": self.t,
        }

    def _histogram(self, ue_xy: np.ndarray) -> np.ndarray:
        edges = np.linspace(0.0, self.config.area_m, UE_HISTOGRAM_BINS + 1)
        hist, _, _ = np.histogram2d(ue_xy[:, 0], ue_xy[:, 1], bins=(edges, edges))
        return (hist / self.config.n_ues).ravel()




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
