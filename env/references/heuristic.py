"""The energy-aware heuristic (docs/DESIGN.md, References): assign the AeBSs to a layout's sites by minimum total
distance and fly them straight there at the speed of least propulsion energy per metre, then hover."""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.optimize import linear_sum_assignment, minimize_scalar

from env.config import AeBSConfig
from env.physics import propulsion_power
from env.references.kmeans import kmeans_snapped_layout
from env.references.validation import _check_config, _check_points

#: Points of the coarse scan of P(v)/v over (0, v_max] that brackets its minimum before the bounded refinement
#: (the scan makes the result independent of whether P(v)/v is unimodal for a user's rotor constants).
_SPEED_SCAN_POINTS = 512
#: Closer than this (m) to its site an AeBS counts as arrived and hovers: commanding the rounding residue
#: (~1e-13 m) would report a non-zero speed for ever.
_ARRIVED_M = 1e-6


def propulsion_energy_per_m(speed_mps: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """Propulsion energy per metre flown, P(V)/V in J/m (Eq. (9) over the speed), for V > 0 m/s."""
    cfg = _check_config(config)
    v = np.asarray(speed_mps, dtype=np.float64)
    if not np.all(np.isfinite(v)) or np.any(v <= 0.0):
        raise ValueError(f"speed_mps must be finite and > 0 m/s, got {speed_mps!r}")
    return propulsion_power(v, cfg) / v


def max_speed_mps(config: AeBSConfig) -> float:
    """Fastest straight-line speed every heading allows: ``max_step_m`` per axis per step, so max_step_m / dt_s."""
    cfg = _check_config(config)
    return cfg.max_step_m / cfg.dt_s


@functools.lru_cache(maxsize=64)
def _min_energy_speed_mps(config: AeBSConfig) -> float:
    v_max = max_speed_mps(config)
    grid = np.linspace(v_max / _SPEED_SCAN_POINTS, v_max, _SPEED_SCAN_POINTS)
    energy = propulsion_energy_per_m(grid, config)
    i = int(np.argmin(energy))
    if i == grid.size - 1:  # still falling at v_max: the cap is the answer
        return float(v_max)
    low = grid[i - 1] if i > 0 else 1e-12 * v_max
    high = grid[i + 1]
    res = minimize_scalar(lambda v: float(propulsion_energy_per_m(v, config)), bounds=(low, high),
                          method="bounded", options={"xatol": 1e-9 * v_max})
    # Brent never evaluates the bounds themselves; keep the scan point if it is (marginally) better.
    return float(res.x) if float(res.fun) <= energy[i] else float(grid[i])


def min_energy_speed_mps(config: AeBSConfig) -> float:
    """The speed (m/s) that minimises propulsion energy per metre, argmin P(V)/V over 0 < V <= max_step_m / dt_s.

    A coarse scan of 512 speeds brackets the minimum, bounded Brent refines it (to 1e-9 v_max); cached per config.
    With the paper's rotor constants it is ~18.05 m/s (docs/DESIGN.md), where P = 186 W against 123 W hovering.
    """
    return _min_energy_speed_mps(_check_config(config))


def assign_sites(aebs_xy: np.ndarray, sites_xy: np.ndarray) -> np.ndarray:
    """Which site each AeBS flies to, (M,) int: the one-to-one assignment of minimum total distance.

    ``aebs_xy`` and ``sites_xy`` are (M, 2) in m; AeBS m goes to ``sites_xy[result[m]]``. Solved exactly by
    ``scipy.optimize.linear_sum_assignment`` on the Euclidean distances (Hungarian-type, O(M^3)). Straight
    segments of a minimum-distance assignment never cross, so the flights do not meet head-on mid-way.
    """
    start = _check_points("aebs_xy", aebs_xy)
    sites = _check_points("sites_xy", sites_xy, n_rows=start.shape[0])
    dist_m = np.sqrt(np.sum((start[:, None, :] - sites[None, :, :]) ** 2, axis=-1))
    rows, cols = linear_sum_assignment(dist_m)
    out = np.empty(start.shape[0], dtype=np.intp)
    out[rows] = cols
    return out


#: Seed of the k-means of :func:`hint_sites`: the hint is a fixed function of the UE layout, and drawing it from
#: the env's generator would change every episode after it.
HINT_KMEANS_SEED = 0


def hint_sites(ue_xy: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """The sites (M, 2) m that ``config.site_hint`` points the AeBSs to (docs/MODEL.md §6): the k-means-snapped
    layout of ``ue_xy`` (:func:`env.references.kmeans_snapped_layout`, ``config.hint_restarts`` restarts) from a
    generator seeded with :data:`HINT_KMEANS_SEED`, its restart chosen by inertia under ``"kmeans_snapped"`` and by
    the hover objective at the mean transmit power under ``"kmeans_snapped_best"``; the env gives each AeBS its
    site with :func:`assign_sites`, as the heuristic does."""
    cfg = _check_config(config)
    if cfg.site_hint == "none":
        raise ValueError("hint_sites needs a config with a site_hint, got site_hint='none'")
    select = "objective" if cfg.site_hint == "kmeans_snapped_best" else "inertia"
    return kmeans_snapped_layout(ue_xy, cfg, np.random.default_rng(HINT_KMEANS_SEED), n_init=cfg.hint_restarts,
                                 select=select)


class EnergyAwareController:
    """Centralised energy-aware reference: assign the AeBSs to ``sites_xy``, fly straight there, then hover.

    At :meth:`reset` every AeBS gets a site by :func:`assign_sites` (minimum total distance from the positions
    given, the env's initial layout); each :meth:`actions` call then moves it along the straight line to its site
    by ``speed_mps * dt_s`` (the last step only by what is left), so it flies at the speed that minimises
    propulsion energy per metre (:func:`min_energy_speed_mps`, the default) and hovers on arrival. The controller
    works on positions only; the env applies its own rules (C4 reverts a colliding move, which just delays that
    AeBS). At the default speed a long flight can take more than ``max_steps`` steps: the episode then ends en
    route.

    Args:
        sites_xy: (M, 2) target sites in m (e.g. :func:`kmeans_layout` or :func:`optimized_layout`).
        config: the scenario (M, ``max_step_m``, ``dt_s``, rotor constants).
        speed_mps: cruise speed in m/s, 0 < speed_mps <= max_step_m / dt_s; None: :func:`min_energy_speed_mps`.
    """

    def __init__(self, sites_xy: np.ndarray, config: AeBSConfig, speed_mps: float | None = None) -> None:
        self.config = _check_config(config)
        self.sites_xy = _check_points("sites_xy", sites_xy, n_rows=self.config.n_aebs)
        v_max = max_speed_mps(self.config)
        if speed_mps is None:
            speed_mps = min_energy_speed_mps(self.config)
        elif (isinstance(speed_mps, bool) or not isinstance(speed_mps, (int, float, np.integer, np.floating))
              or not math.isfinite(speed_mps) or not 0.0 < speed_mps <= v_max):
            raise ValueError(f"speed_mps must be a number in (0, {v_max}] m/s (max_step_m / dt_s), got {speed_mps!r}")
        self.speed_mps = float(speed_mps)
        self.targets_xy: np.ndarray | None = None  #: (M, 2) site of each AeBS, m; set by reset()

    def reset(self, aebs_xy: np.ndarray) -> np.ndarray:
        """Assign the sites from the positions ``aebs_xy`` (M, 2) m; returns the (M, 2) target of each AeBS."""
        start = _check_points("aebs_xy", aebs_xy, n_rows=self.config.n_aebs)
        self.targets_xy = self.sites_xy[assign_sites(start, self.sites_xy)]
        return self.targets_xy.copy()

    def displacement_m(self, aebs_xy: np.ndarray) -> np.ndarray:
        """(M, 2) move of this step in m: towards the target, length min(speed_mps * dt_s, distance left)."""
        if self.targets_xy is None:
            raise RuntimeError("call reset(aebs_xy) at the start of the episode first")
        pos = _check_points("aebs_xy", aebs_xy, n_rows=self.config.n_aebs)
        delta = self.targets_xy - pos
        left_m = np.sqrt(np.sum(delta * delta, axis=1))
        step_m = np.minimum(self.speed_mps * self.config.dt_s, left_m)
        scale = np.divide(step_m, left_m, out=np.zeros_like(left_m), where=left_m > _ARRIVED_M)
        return delta * scale[:, None]

    def actions(self, aebs_xy: np.ndarray) -> np.ndarray:
        """(M, 2) env actions in [-1, 1] (the move divided by ``max_step_m``, the env's scale)."""
        # |each axis| <= speed_mps * dt_s <= max_step_m, so the clip only removes rounding.
        return np.clip(self.displacement_m(aebs_xy) / self.config.max_step_m, -1.0, 1.0)
