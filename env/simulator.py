"""The Dec-POMDP dynamics of docs/MODEL.md §6, shared by the PettingZoo and the Gymnasium front ends.

One :class:`AeBSSimulator` holds the state of one episode (AeBS positions, transmit powers, UE layout) and
advances it by one Δt step: move with clipping, resolve collisions (C4), evaluate Eqs. (1)–(12), build the
observations, the global state and the shared reward. :class:`BatchedAeBSSimulator` does the same for n copies at
once (the training env of ``env.vec_env``).

The single and the batched simulator run the same step functions over leading copy dimensions, which keeps them
bit-identical by construction (tested); the observations and the state are built in :mod:`env.observations`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from env import credit, physics, qos
from env.config import SITE_HINT_DIM, AeBSConfig
from env.observations import (
    Tables,
    agent_observation_bounds,
    local_observations,
    site_hint_observations,
    state_parts,
    tables_of,
    ue_cell_counts,
    ue_histogram,
)
from env.references import heuristic as refs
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
    #: ``agent_reward="difference"``: (M,) each AeBS's marginal contribution to the objective, Mbit/J (else None)
    marginal_contribution_mbit_per_j: np.ndarray | None = None
    #: ``agent_reward="difference"``: (M,) each agent's reward, its contribution minus the team's penalties
    agent_reward: np.ndarray | None = None


def _move(
    previous: np.ndarray, actions: np.ndarray, cfg: AeBSConfig, tables: Tables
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


def _agent_observations(
    cfg: AeBSConfig, tables: Tables, sim: AeBSSimulator | BatchedAeBSSimulator, pos: np.ndarray, out: np.ndarray
) -> None:
    """Write the (..., M, obs_dim) observations of ``sim``'s present state into ``out`` (any float dtype: computed
    in float64, rounded once on writing); ``pos`` (..., 2M) are the flattened positions / area."""
    assert sim.metrics is not None, "call reset() first"
    if cfg.obs_mode == "local":
        if cfg.site_hint == "none":
            local_observations(cfg, tables, sim.aebs_xy, _current_ue_counts(sim), sim._dist_m, sim.metrics, pos, out)
            return
        base = cfg.agent_obs_dim - SITE_HINT_DIM
        local_observations(cfg, tables, sim.aebs_xy, _current_ue_counts(sim), sim._dist_m, sim.metrics, pos,
                           out[..., :base])
        site_hint_observations(cfg, sim.aebs_xy, sim.site_xy, out[..., base:])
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
    for part in state_parts(cfg, pos, sim.tx_power_w, sim.metrics, sim._ue_histogram):
        out[..., start : start + part.shape[-1]] = part
        start += part.shape[-1]
    return out


def _current_ue_counts(sim: AeBSSimulator | BatchedAeBSSimulator) -> np.ndarray:
    """The local observation's UE counts (:func:`env.observations.ue_cell_counts`) of ``sim``'s present positions: those of the last
    step if they are still of its positions (after a step they are: the observation is of the positions the physics
    evaluated), else fresh ones from fresh (AeBS, UE) arrays, both kept for the next call."""
    pairs = sim._pairs
    if sim._ue_counts is None or pairs is None or pairs.aebs_xy is not sim.aebs_xy or pairs.ue_xy is not sim.ue_xy:
        pairs = sim._pairs = physics.pair_arrays(sim.aebs_xy, sim.ue_xy, reuse=pairs)
        sim._ue_counts = ue_cell_counts(sim.config, sim._tables, pairs)
    return sim._ue_counts


def _reward(cfg: AeBSConfig, metrics: physics.DeploymentMetrics, collisions, clipped_m, baseline=0.0):
    if cfg.objective == "ee":
        reward = metrics.energy_efficiency * 1e-6 - cfg.collision_penalty * collisions
    else:
        objective = qos.objective_value(metrics.energy_efficiency, metrics.rate_shortfall, cfg)
        reward = objective * 1e-6 - cfg.collision_penalty * collisions
    if cfg.boundary_penalty:
        reward = reward - cfg.boundary_penalty * clipped_m / 100.0
    if cfg.reward_baseline != "none":
        reward = reward - baseline
    return reward


def _hint_baseline_mbit_per_j(cfg: AeBSConfig, site_xy: np.ndarray, ue_xy: np.ndarray,
                              tx_power_w: np.ndarray) -> np.ndarray:
    """(...) the hover objective in Mbit/J of the hinted sites ``site_xy`` (..., M, 2) at the powers ``tx_power_w``:
    what ``reward_baseline="hint"`` subtracts from every step's reward of the episode."""
    metrics = physics._evaluate(site_xy, ue_xy, tx_power_w, cfg, None)
    return qos.objective_value(metrics.energy_efficiency, metrics.rate_shortfall, cfg) * 1e-6


def _difference_rewards(cfg: AeBSConfig, sim: Any, metrics: physics.DeploymentMetrics, speed_mps: np.ndarray,
                        collisions, clipped_m):
    """(..., M) marginal contributions in Mbit/J and the agents' rewards under ``agent_reward="difference"``: the
    contribution with the shared reward's penalties (in the same order of operations as :func:`_reward`). The
    step's own ``metrics`` are the full layout's: only the M counterfactual layouts are evaluated."""
    contribution = credit.marginal_contributions(sim.aebs_xy, sim.ue_xy, sim.tx_power_w, cfg, speed_mps,
                                                 full=metrics) * 1e-6
    reward = contribution - cfg.collision_penalty * np.asarray(collisions)[..., None]
    if cfg.boundary_penalty:
        reward = reward - cfg.boundary_penalty * np.asarray(clipped_m)[..., None] / 100.0
    return contribution, reward


def _hinted_sites(cfg: AeBSConfig, fixed_sites: np.ndarray | None, layout: np.ndarray | None,
                  aebs_xy: np.ndarray) -> np.ndarray:
    """(M, 2) m: the site hint of each AeBS at reset, the sites of ``layout`` (None: the fixed layout, whose sites
    are computed once) given out by the heuristic's assignment from the positions ``aebs_xy``."""
    sites = fixed_sites if layout is None else refs.hint_sites(layout, cfg)
    return sites[refs.assign_sites(aebs_xy, sites)]


def _fixed_hint_sites(config: AeBSConfig, fixed_ue_xy: np.ndarray) -> np.ndarray | None:
    """The site hint's sites of the fixed UE layout, computed once (None without a hint, or with a layout that
    changes every episode)."""
    if config.site_hint == "none" or config.resample_ues:
        return None
    return refs.hint_sites(fixed_ue_xy, config)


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
        self._tables = tables_of(config)
        self._hover_power_w = self._tables.hover_power_w
        self._fixed_ue_xy = _fixed_ues(config)
        self.ue_xy = self._fixed_ue_xy
        self._ue_histogram = ue_histogram(config, self.ue_xy)
        self._fixed_sites = _fixed_hint_sites(config, self._fixed_ue_xy)
        self.site_xy: np.ndarray | None = None  #: (M, 2) m, the site each AeBS is hinted to, set at reset
        #: ``reward_baseline="hint"``: the hover objective of the sites, Mbit/J, set at reset (else 0)
        self.reward_baseline_mbit_per_j = 0.0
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
            self._ue_histogram = ue_histogram(cfg, layout)
        if cfg.site_hint != "none":
            fixed = layout is self._fixed_ue_xy
            self.site_xy = _hinted_sites(cfg, self._fixed_sites, None if fixed else layout, self.aebs_xy)
        if cfg.reward_baseline == "hint":
            self.reward_baseline_mbit_per_j = float(
                _hint_baseline_mbit_per_j(cfg, self.site_xy, self.ue_xy, self.tx_power_w))
        self.t = 0
        self._dist_m = pairwise_distance_m(self.aebs_xy)
        self.metrics = physics._evaluate(self.aebs_xy, self.ue_xy, self.tx_power_w, cfg, None)
        return self.metrics

    def step(self, actions: np.ndarray) -> StepOutcome:
        """Advance one Δt with ``actions`` (M, 2) in [-1, 1] (already validated and clipped by the caller)."""
        metrics, collisions, speed_mps, clipped_m = _advance(self, actions)
        collisions, clipped_m = int(collisions), float(clipped_m)
        reward = float(_reward(self.config, metrics, collisions, clipped_m, self.reward_baseline_mbit_per_j))
        if self.config.agent_reward == "difference":
            contribution, agent_reward = _difference_rewards(self.config, self, metrics, speed_mps, collisions, clipped_m)
            return StepOutcome(reward, metrics, collisions, speed_mps, clipped_m, contribution, agent_reward)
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
        return state_parts(self.config, pos, self.tx_power_w, self.metrics, self._ue_histogram)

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
            **_credit_info(outcome),
        }

    def _histogram(self, ue_xy: np.ndarray) -> np.ndarray:
        return ue_histogram(self.config, ue_xy)


@dataclass(frozen=True)
class BatchedStepOutcome:
    """What one step of :class:`BatchedAeBSSimulator` produced, one entry per copy."""

    reward: np.ndarray  #: (n,) float64
    collisions: np.ndarray  #: (n,) int, attempted colliding pairs (before reverting)
    speed_mps: np.ndarray  #: (n, M) realised horizontal speed
    clipped_m: np.ndarray  #: (n,) distance cut off by the area boundary
    marginal_contribution_mbit_per_j: np.ndarray | None = None  #: (n, M), ``agent_reward="difference"`` (see StepOutcome)
    agent_reward: np.ndarray | None = None  #: (n, M), ``agent_reward="difference"`` (see StepOutcome)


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
        self._tables = tables_of(config)
        self._fixed_ue_xy = _fixed_ues(config)
        fixed_histogram = ue_histogram(config, self._fixed_ue_xy)
        self.ue_xy = np.repeat(self._fixed_ue_xy[None], n, axis=0)  #: (n, U, 2) m
        self._ue_histogram = np.repeat(fixed_histogram[None], n, axis=0)
        self._fixed_histogram = fixed_histogram
        self._fixed_sites = _fixed_hint_sites(config, self._fixed_ue_xy)
        self.site_xy = np.zeros((n, m, 2)) if config.site_hint != "none" else None  #: (n, M, 2) m, the hinted sites
        self.reward_baseline_mbit_per_j = np.zeros(n)  #: (n,) see :attr:`AeBSSimulator.reward_baseline_mbit_per_j`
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
                self._ue_histogram[i] = ue_histogram(cfg, layout)
            else:  # the fixed layout (again, after an episode over a given one)
                self.ue_xy[i] = self._fixed_ue_xy
                self._ue_histogram[i] = self._fixed_histogram
            if self.site_xy is not None:
                self.site_xy[i] = _hinted_sites(cfg, self._fixed_sites, layout, self.aebs_xy[i])
        if cfg.reward_baseline == "hint":
            self.reward_baseline_mbit_per_j[idx] = _hint_baseline_mbit_per_j(
                cfg, self.site_xy[idx], self.ue_xy[idx], self.tx_power_w[idx])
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
        reward = _reward(self.config, metrics, collisions, clipped_m, self.reward_baseline_mbit_per_j)
        if self.config.agent_reward == "difference":
            contribution, agent_reward = _difference_rewards(self.config, self, metrics, speed_mps, collisions, clipped_m)
            return BatchedStepOutcome(reward, collisions, speed_mps, clipped_m, contribution, agent_reward)
        return BatchedStepOutcome(reward, collisions, speed_mps, clipped_m)

    def load_tiled(self, source: BatchedAeBSSimulator, k: int) -> None:
        """Set this simulation to ``k`` copies of each copy of ``source`` (copy c of ``source`` becomes copies
        c * k .. c * k + k - 1): the state a step starts from, so that stepping them evaluates k actions from each of
        ``source``'s states while ``source`` stays as it is (:meth:`env.AeBSVecEnv.simulate_actions`)."""
        if source.config != self.config or source.n_envs * k != self.n_envs:
            raise ValueError(f"load_tiled needs a source of the same config and {self.n_envs} / k copies, got "
                             f"{source.n_envs} copies and k={k!r}")
        if source.metrics is None:
            raise RuntimeError("call reset() on the source first")

        def tiled(a: np.ndarray) -> np.ndarray:
            return np.repeat(a, k, axis=0)

        self.ue_xy, self._ue_histogram = tiled(source.ue_xy), tiled(source._ue_histogram)
        self.site_xy = None if source.site_xy is None else tiled(source.site_xy)
        self.reward_baseline_mbit_per_j = tiled(source.reward_baseline_mbit_per_j)
        self.aebs_xy, self.tx_power_w, self.t = tiled(source.aebs_xy), tiled(source.tx_power_w), tiled(source.t)
        self._dist_m = tiled(source._dist_m)
        self.metrics = physics.DeploymentMetrics(**{f: tiled(np.asarray(getattr(source.metrics, f)))
                                                    for f in _METRIC_FIELDS})
        self._ue_counts = None  # of the source's positions: the step recomputes them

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
            **_credit_info(outcome),
        }
        keys = list(columns)
        return [dict(zip(keys, row)) for row in zip(*(np.asarray(v).tolist() for v in columns.values()))]


_METRIC_FIELDS = tuple(f.name for f in fields(physics.DeploymentMetrics))


def _credit_info(outcome: StepOutcome | BatchedStepOutcome | None) -> dict[str, Any]:
    """``{"marginal_contribution_mbit_per_j": M floats}`` (a list, per copy) after a step under
    ``agent_reward="difference"``; nothing otherwise, and nothing at a reset."""
    if outcome is None or outcome.marginal_contribution_mbit_per_j is None:
        return {}
    return {"marginal_contribution_mbit_per_j": outcome.marginal_contribution_mbit_per_j.tolist()}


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
    if cfg.hint_snap_to_ue:
        actions = snapped_residual_to_move(cfg, previous, sim.site_xy, sim.ue_xy, actions)
    elif cfg.hint_residual_m > 0.0:
        actions = residual_to_move(cfg, previous, sim.site_xy, actions)
    proposed, dist, collisions, clipped_m = _move(previous, actions, cfg, sim._tables)
    speed_mps = _speed_mps(previous, proposed, cfg)
    # the (AeBS, UE) offsets and distances of the new positions, once for the physics and the local observation;
    # the observation's UE counts first, while its arrays are fresh (the physics then reuses some as scratch)
    pairs = physics.pair_arrays(proposed, sim.ue_xy, reuse=sim._pairs)
    sim._ue_counts = ue_cell_counts(cfg, sim._tables, pairs) if cfg.obs_mode == "local" else None
    metrics = physics._evaluate(proposed, sim.ue_xy, sim.tx_power_w, cfg, speed_mps, pairs)
    sim.aebs_xy, sim._dist_m, sim.metrics, sim._pairs = proposed, dist, metrics, pairs
    sim.t += 1
    return metrics, collisions, speed_mps, clipped_m


def residual_to_move(cfg: AeBSConfig, aebs_xy: np.ndarray, site_xy: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """The move actions (..., M, 2) in [-1, 1] of residual actions under ``hint_residual_m`` (docs/MODEL.md §6):
    the move onto the hinted site (clipped to ``max_step_m`` per axis) plus ``hint_residual_m`` m per axis times the
    residual, clipped to ``max_step_m`` again. A zero residual flies to the site at full speed and hovers on it; an
    AeBS can hover anywhere within ``hint_residual_m`` per axis of its site, and nowhere farther."""
    scale = cfg.hint_residual_m / cfg.max_step_m
    move = np.clip((site_xy - aebs_xy) / cfg.max_step_m, -1.0, 1.0) + scale * residual
    return np.clip(move, -1.0, 1.0, out=move)


def snapped_residual_to_move(cfg: AeBSConfig, aebs_xy: np.ndarray, site_xy: np.ndarray, ue_xy: np.ndarray,
                             residual: np.ndarray) -> np.ndarray:
    """The move actions (..., M, 2) in [-1, 1] under ``hint_snap_to_ue`` (docs/MODEL.md §6): the residual's target,
    the site plus ``hint_residual_m`` m per axis times the residual, moved onto its nearest UE of ``ue_xy``
    ((..., U, 2), ties to the lower index); the move is the offset to it, clipped to ``max_step_m`` per axis. Every
    action hovers the AeBS right above a UE, so a policy chooses among the UEs rather than steering to a point; the
    zero residual chooses the hinted site (k-means snapped sites are UEs)."""
    target = site_xy + cfg.hint_residual_m * residual
    d2 = np.sum((target[..., :, None, :] - ue_xy[..., None, :, :]) ** 2, axis=-1)  # (..., M, U)
    nearest = np.take_along_axis(ue_xy, np.argmin(d2, axis=-1)[..., None], axis=-2)  # (..., M, 2)
    move = (nearest - aebs_xy) / cfg.max_step_m
    return np.clip(move, -1.0, 1.0, out=move)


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
