"""The Dec-POMDP dynamics of ENV_SPEC §6, shared by the PettingZoo and the Gymnasium front ends.

One :class:`AeBSSimulator` holds the state of one episode (AeBS positions, transmit powers, UE layout) and
advances it by one Δt step: move with clipping, resolve collisions (C4), evaluate Eqs. (1)–(12), build the
observations, the global state and the shared reward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from env import physics
from env.config import AeBSConfig
from env.sampling import pairwise_distance_m, sample_separated_positions, sample_tx_power, sample_ues

_UE_HISTOGRAM_BINS = 10


@dataclass(frozen=True)
class StepOutcome:
    """What one step produced besides the new state."""

    reward: float
    metrics: physics.DeploymentMetrics
    collisions: int  #: attempted colliding pairs (before reverting)
    speed_mps: np.ndarray  #: (M,) realised horizontal speed
    clipped_m: float  #: total distance cut off by the area boundary


class AeBSSimulator:
    """State and transition of the multi-AeBS deployment Dec-POMDP (ENV_SPEC §6).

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
        self._obs_order = np.concatenate([np.arange(m)[:, None], others], axis=1)
        self._others = others
        self._rows = np.arange(m)[:, None]
        self._diag = np.eye(m, dtype=bool)
        self._hover_power_w = float(physics.propulsion_power(0.0, config))
        self.ue_xy = sample_ues(config, np.random.default_rng(config.ue_seed))
        self._ue_histogram = self._histogram(self.ue_xy)
        self.aebs_xy = np.zeros((m, 2))
        self.tx_power_w = np.full(m, config.tx_power_mean_w)
        self.t = 0
        self.metrics: physics.DeploymentMetrics | None = None
        self._dist_m = np.zeros((m, m))

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator) -> physics.DeploymentMetrics:
        """Start an episode: separated uniform positions, fresh transmit powers (and UEs if resampled)."""
        cfg = self.config
        if cfg.resample_ues:
            self.ue_xy = sample_ues(cfg, rng)
            self._ue_histogram = self._histogram(self.ue_xy)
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
        proposed = np.clip(target, 0.0, cfg.area_m)
        clipped_m = float(np.sqrt(((target - proposed) ** 2).sum(axis=-1)).sum()) if cfg.boundary_penalty else 0.0

        dist = pairwise_distance_m(proposed)
        close = (dist < cfg.min_separation_m) & ~self._diag
        collisions = int(close.sum()) // 2
        if collisions:
            # C4: colliding AeBSs fall back to where they were; repeat, since a fallback can hit a newcomer.
            # Terminates because the previous configuration was collision-free.
            while True:
                offenders = close.any(axis=1)
                if not offenders.any():
                    break
                proposed = np.where(offenders[:, None], previous, proposed)
                dist = pairwise_distance_m(proposed)
                close = (dist < cfg.min_separation_m) & ~self._diag

        displacement = proposed - previous
        speed_mps = np.sqrt((displacement * displacement).sum(axis=-1)) / cfg.dt_s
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
        cfg = self.config
        pos = self.aebs_xy / cfg.area_m
        visible = self._dist_m <= cfg.obs_range_m
        masked = np.where(visible[:, :, None], pos[None, :, :], 0.0)  # (M, M, 2): row i = what i sees of j
        obs = masked[self._rows, self._obs_order].reshape(cfg.n_aebs, 2 * cfg.n_aebs)
        if cfg.obs_visibility_bits:
            obs = np.concatenate([obs, visible[self._rows, self._others]], axis=1)
        return obs.astype(np.float32)

    def state(self) -> np.ndarray:
        """Global state (state_dim,) float32: positions / area, P_m / P_mean, N_m / N_UE (+ UE histogram)."""
        cfg = self.config
        assert self.metrics is not None, "call reset() first"
        parts = [
            (self.aebs_xy / cfg.area_m).ravel(),
            self.tx_power_w / cfg.tx_power_mean_w,
            self.metrics.ues_per_aebs / cfg.n_ues,
        ]
        if cfg.resample_ues:
            parts.append(self._ue_histogram)
        return np.concatenate(parts).astype(np.float32)

    def info(self, outcome: StepOutcome | None = None) -> dict[str, float]:
        """The per-step diagnostics of ENV_SPEC §6/§8 (identical for every agent)."""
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
        edges = np.linspace(0.0, self.config.area_m, _UE_HISTOGRAM_BINS + 1)
        hist, _, _ = np.histogram2d(ue_xy[:, 0], ue_xy[:, 1], bins=(edges, edges))
        return (hist / self.config.n_ues).ravel()


def validate_actions(actions: object, n_aebs: int, name: str = "actions") -> np.ndarray:
    """(M, 2) float64 actions from ``actions`` of shape (M, 2) or (2M,): NaN/inf or a wrong shape raise ValueError.

    Finite values outside [-1, 1] are clipped to the action space, as SB3 does for its own Box actions.
    """
    try:
        arr = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {type(actions).__name__}") from exc
    if arr.shape == (2 * n_aebs,):
        arr = arr.reshape(n_aebs, 2)
    elif arr.shape != (n_aebs, 2):
        raise ValueError(f"{name} must have shape ({2 * n_aebs},) or ({n_aebs}, 2), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return np.clip(arr, -1.0, 1.0)
