"""Validated, frozen configuration of the multi-AeBS environment (docs/MODEL.md §2).

Every physical quantity is in SI units and carries its unit in its name.
Tags in the comments: [P] paper, [R] cited reference, [D] our decision (docs/MODEL.md §2.4).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

#: Al-Hourani (2014) S-curve constants (alpha, beta, eta_los_db, eta_nlos_db), paper Table 3 [P] (+ dense urban [R]).
SCENARIOS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "highrise_urban": (27.23, 0.08, 2.3, 34.0),
}

#: How communication power is counted (docs/MODEL.md §1.11). "per_ue" is the literal Eq. (10) and the default.
PC_MODES = ("per_ue", "active_beams", "per_bs")
#: Bound on the magnitude of the dB-valued fields (antenna gains, noise figure; noise density within 3x this).
_MAX_ABS_DB = 100.0
#: Resource share of Eq. (7): "corrected" = min(1, N_b / N_m) (default); "literal" = the printed, inverted version.
ETA_MODES = ("corrected", "literal")
#: What an agent observes: "paper" = docs/MODEL.md §6 exactly (positions only); "local" = what an AeBS senses itself
#: (UE counts around it, its own load and rate share, its neighbours as relative offsets; docs/DESIGN.md).
OBS_MODES = ("paper", "local")
#: What the shared reward and the references maximise (docs/MODEL.md §10): "ee" = the paper's system energy
#: efficiency (the default); "ee_qos" = EE with a penalty on every UE's shortfall below ``min_rate_bps``.
OBJECTIVES = ("ee", "ee_qos")
#: What each agent is rewarded with (docs/MODEL.md §8): "shared" = the team reward, the same for every agent (the
#: paper); "difference" = its marginal contribution to the objective (``env.credit``), with the team's penalties.
AGENT_REWARDS = ("shared", "difference")
#: What the team reward is measured against (docs/MODEL.md §6): "none" = the objective itself (the paper); "hint" =
#: the objective minus the hover objective of the episode's hinted sites at its transmit powers, a constant per
#: episode, so the best policy is unchanged and the reward is what the layout adds to its teacher.
REWARD_BASELINES = ("none", "hint")
#: What an agent is told of its site (docs/MODEL.md §6, "the site hint"): "none" (the default); "kmeans_snapped" =
#: the offset to the site the energy-aware heuristic would fly it to (k-means snapped, assigned at reset by minimum
#: total distance); "kmeans_snapped_best" = the same with the k-means restart whose snapped layout has the highest
#: objective (``kmeans_snapped_layout(select="objective")``). "local" mode only.
SITE_HINTS = ("none", "kmeans_snapped", "kmeans_snapped_best")
#: Length of the site hint in an agent's observation: (dx, dy) / area_m and clip((dx, dy) / max_step_m, -1, 1).
SITE_HINT_DIM = 4
#: How UE layouts are drawn (docs/DESIGN.md "UE layouts"): "uniform" = i.i.d. on the square (docs/MODEL.md §2.4);
#: "hotspots" = a Gaussian mixture, ``hotspot_fraction`` of the UEs around ``n_hotspots`` uniform centres.
UE_DISTRIBUTIONS = ("uniform", "hotspots")
#: Most hotspots of a "hotspots" layout.
MAX_HOTSPOTS = 1_000
#: Side of the global state's UE histogram (a UE_HISTOGRAM_BINS x UE_HISTOGRAM_BINS grid over the area).
UE_HISTOGRAM_BINS = 10
#: [low, high] of numeric fields (None: no bound beyond the sign check). Beyond them the model leaves float64
#: (altitude 1e308 overflows the distance, a 1e-320 W power is denormal and turns observations into NaN, a 1e308
#: penalty makes the reward -inf) or memory runs out (10^9 UEs); every realistic deployment lies far inside.
BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "n_aebs": (None, 1_000), "n_ues": (None, 100_000), "n_beams": (None, 100_000), "max_steps": (None, 1_000_000),
    "tx_power_mean_w": (1e-6, 1e6), "tx_power_std_w": (None, 1e6), "tx_power_min_w": (1e-9, 1e6),
    "altitude_m": (1e-2, 1e5), "area_m": (1.0, 1e7), "max_step_m": (None, 1e7), "obs_range_m": (None, 1e8),
    "sensing_range_m": (None, 1e8), "dt_s": (1e-3, 1e6), "carrier_freq_hz": (1e6, 1e13), "bandwidth_hz": (1.0, 1e12),
    "speed_of_light_mps": (1e6, 1e9), "blade_profile_power_w": (None, 1e6), "induced_power_w": (None, 1e6),
    "tip_speed_mps": (0.1, 1e4), "mean_induced_speed_mps": (1e-2, 1e3), "fuselage_drag_ratio": (None, 1e3),
    "air_density_kg_m3": (None, 1e3), "rotor_solidity": (None, 10.0), "rotor_disc_area_m2": (None, 1e4),
    "collision_penalty": (None, 1e6), "boundary_penalty": (None, 1e6),
    "min_rate_bps": (None, 1e12), "qos_penalty_mbit_per_j": (None, 1e6),
}
#: Bound on n_aebs * n_ues: the (AeBS, UE) arrays of one step stay a few MB.
MAX_AEBS_X_UES = 1_000_000


@dataclass(frozen=True)
class AeBSConfig:
    """Every parameter of the simulation; invalid values raise ``ValueError`` naming the field.

    The defaults reproduce docs/MODEL.md (urban, M = 10, 100 UEs, N_b = 4, P_m ~ N(20 W, (2 W)^2)).
    """

    # --- scenario and sizes [P]/[D]
    scenario: str = "urban"
    n_aebs: int = 10
    n_ues: int = 100
    n_beams: int = 4
    # --- transmit power per AeBS, drawn at each reset [D]
    tx_power_mean_w: float = 20.0
    tx_power_std_w: float = 2.0
    tx_power_min_w: float = 0.1
    # --- geometry [P]
    altitude_m: float = 20.0
    area_m: float = 2000.0
    max_step_m: float = 100.0
    obs_range_m: float = 200.0
    ue_height_m: float = 0.0
    # --- time [D]
    dt_s: float = 1.0
    max_steps: int = 50
    # --- constraint C4 [D]
    min_separation_m: float = 10.0
    # --- radio [P] / [D]
    carrier_freq_hz: float = 30e9
    bandwidth_hz: float = 150e6
    pilot_ratio: float = 2e-4
    noise_density_dbm_per_hz: float = -174.0
    speed_of_light_mps: float = 3e8
    gain_tx_dbi: float = 0.0
    gain_rx_dbi: float = 0.0
    noise_figure_db: float = 0.0
    # --- propulsion, paper Table 1 [P]
    blade_profile_power_w: float = 112.203
    induced_power_w: float = 10.574
    tip_speed_mps: float = 60.0
    mean_induced_speed_mps: float = 2.486
    fuselage_drag_ratio: float = 0.5
    air_density_kg_m3: float = 1.225
    rotor_solidity: float = 0.0832
    rotor_disc_area_m2: float = 0.2827
    # --- model variants (docs/MODEL.md §1.8, §1.11)
    pc_mode: str = "per_ue"
    eta_mode: str = "corrected"
    idle_aebs_transmit: bool = True
    # --- UE layout [D]
    ue_seed: int = 0
    resample_ues: bool = False
    ue_distribution: str = "uniform"  #: "uniform" or "hotspots" (UE_DISTRIBUTIONS)
    n_hotspots: int = 3  #: "hotspots": number of Gaussian clusters, in [1, MAX_HOTSPOTS]
    hotspot_spread_m: float = 100.0  #: "hotspots": per-axis standard deviation of a cluster, in (0, area_m]
    hotspot_fraction: float = 0.8  #: "hotspots": share of the UEs in clusters (the rest uniform), in [0, 1]
    # --- reward shaping [D]
    collision_penalty: float = 1.0
    boundary_penalty: float = 0.0
    agent_reward: str = "shared"  #: "shared" (the paper) or "difference" (AGENT_REWARDS); the team reward is unchanged
    reward_baseline: str = "none"  #: "none" (the paper) or "hint": minus the hinted sites' objective (REWARD_BASELINES)
    # --- objective and per-user quality of service [D] (docs/MODEL.md §10)
    objective: str = "ee"  #: "ee" (the paper) or "ee_qos" (OBJECTIVES)
    min_rate_bps: float = 10e6  #: the per-UE minimum rate: coverage counts UEs at or above it; "ee_qos" enforces it
    qos_penalty_mbit_per_j: float = 100.0  #: "ee_qos": Mbit/J taken off per unit of mean relative rate shortfall
    # --- observation extension (off by default, docs/MODEL.md §6)
    obs_visibility_bits: bool = False
    # --- observation mode [D]: "paper" (docs/MODEL.md §6) or "local" (sensed UE counts, load, neighbour offsets)
    obs_mode: str = "local"
    sensing_range_m: float = 1000.0  #: "local": UEs within this horizontal distance are counted (inclusive)
    sensing_sectors: int = 8  #: "local": angular sectors of the UE counts
    sensing_rings: int = 3  #: "local": rings of the UE counts, outer radii sensing_range_m * (k / rings)^2
    site_hint: str = "none"  #: "local": the offset to a heuristic's site is observed (SITE_HINTS)
    #: with a site_hint, > 0: the action is a residual of at most this many m per axis around the move onto the
    #: hinted site (docs/MODEL.md §6); 0: the action is the move itself
    hint_residual_m: float = 0.0
    #: with hint_residual_m > 0: the residual's target (the site plus hint_residual_m m per axis times the action)
    #: is moved onto its nearest UE, and the AeBS flies there at full speed (docs/MODEL.md §6)
    hint_snap_to_ue: bool = False
    #: with a site_hint: the k-means restarts the hint's layout is chosen from (docs/MODEL.md §6)
    hint_restarts: int = 10

    def __post_init__(self) -> None:
        self._check_choice("scenario", SCENARIOS)
        self._check_choice("pc_mode", PC_MODES)
        self._check_choice("eta_mode", ETA_MODES)
        self._check_choice("obs_mode", OBS_MODES)
        self._check_choice("ue_distribution", UE_DISTRIBUTIONS)
        self._check_choice("objective", OBJECTIVES)
        self._check_choice("agent_reward", AGENT_REWARDS)
        self._check_choice("site_hint", SITE_HINTS)
        self._check_choice("reward_baseline", REWARD_BASELINES)
        for name in ("n_aebs", "n_ues", "n_beams", "max_steps", "sensing_sectors", "sensing_rings", "n_hotspots"):
            self._check_int(name, minimum=1)
        self._check_int("ue_seed", minimum=0)
        self._check_int("hint_restarts", minimum=1)
        if self.agent_reward == "difference" and self.n_aebs < 2:
            raise ValueError(f"agent_reward='difference' needs n_aebs >= 2 (an AeBS's contribution is the objective "
                             f"with it minus without it), got n_aebs={self.n_aebs}")
        for name in ("resample_ues", "idle_aebs_transmit", "obs_visibility_bits", "hint_snap_to_ue"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        positive = (
            "tx_power_mean_w", "tx_power_min_w", "altitude_m", "area_m", "max_step_m", "obs_range_m", "dt_s",
            "carrier_freq_hz", "bandwidth_hz", "speed_of_light_mps", "blade_profile_power_w", "induced_power_w",
            "tip_speed_mps", "mean_induced_speed_mps", "air_density_kg_m3", "rotor_solidity", "rotor_disc_area_m2",
            "sensing_range_m", "hotspot_spread_m",
        )
        for name in positive:
            self._check_float(name, minimum=0.0, strict=True)
        non_negative = (
            "tx_power_std_w", "ue_height_m", "min_separation_m", "fuselage_drag_ratio",
            "collision_penalty", "boundary_penalty", "noise_figure_db", "hotspot_fraction", "min_rate_bps",
            "qos_penalty_mbit_per_j", "hint_residual_m",
        )
        for name in non_negative:
            self._check_float(name, minimum=0.0)
        for name in ("noise_density_dbm_per_hz", "gain_tx_dbi", "gain_rx_dbi", "pilot_ratio"):
            self._check_float(name)
        # dB quantities are bounded (generously) so that their linear values can neither overflow nor vanish.
        for name, low, high in (
            ("gain_tx_dbi", -_MAX_ABS_DB, _MAX_ABS_DB),
            ("gain_rx_dbi", -_MAX_ABS_DB, _MAX_ABS_DB),
            ("noise_figure_db", 0.0, _MAX_ABS_DB),
            ("noise_density_dbm_per_hz", -3.0 * _MAX_ABS_DB, 0.0),
        ):
            if not low <= getattr(self, name) <= high:
                raise ValueError(f"{name} must be in [{low}, {high}] dB, got {getattr(self, name)!r}")
        for name, (low, high) in BOUNDS.items():
            value = getattr(self, name)
            if (low is not None and value < low) or (high is not None and value > high):
                allowed = f"<= {high:g}" if low is None else f"in [{low:g}, {high:g}]"
                raise ValueError(f"{name} must be {allowed}, got {value!r}")
        # The hotspot fields' own ranges hold whatever the distribution (a config never carries a value that fails
        # the moment ue_distribution becomes "hotspots"); the spread's bound by the area only with hotspots, so a
        # small area with uniform UEs needs no hotspot field set.
        if self.n_hotspots > MAX_HOTSPOTS:
            raise ValueError(f"n_hotspots must be in [1, {MAX_HOTSPOTS}], got {self.n_hotspots!r}")
        if self.ue_distribution == "hotspots" and self.hotspot_spread_m > self.area_m:
            raise ValueError(f"hotspot_spread_m must be in (0, area_m={self.area_m}] m, got {self.hotspot_spread_m!r}")
        if self.hotspot_fraction > 1.0:
            raise ValueError(f"hotspot_fraction must be in [0, 1], got {self.hotspot_fraction!r}")
        if self.n_aebs * self.n_ues > MAX_AEBS_X_UES:
            raise ValueError(f"n_aebs * n_ues must be <= {MAX_AEBS_X_UES:,}, got {self.n_aebs} * {self.n_ues}")
        if not 0.0 <= self.pilot_ratio < 1.0:
            raise ValueError(f"pilot_ratio must be in [0, 1), got {self.pilot_ratio!r}")
        if self.ue_height_m >= self.altitude_m:
            raise ValueError(
                f"ue_height_m must be below altitude_m={self.altitude_m}, got {self.ue_height_m!r}"
            )
        if self.sensing_sectors > 64 or self.sensing_rings > 16:
            raise ValueError(
                f"sensing_sectors must be <= 64 and sensing_rings <= 16, got {self.sensing_sectors} and "
                f"{self.sensing_rings}"
            )
        if self.obs_mode == "local" and self.obs_visibility_bits:
            raise ValueError(
                "obs_visibility_bits applies to obs_mode='paper' only (obs_mode='local' always carries a presence "
                "bit per neighbour slot)"
            )
        if self.site_hint != "none" and self.obs_mode != "local":
            raise ValueError(f"site_hint={self.site_hint!r} applies to obs_mode='local' only, got "
                             f"obs_mode={self.obs_mode!r} (use site_hint='none')")
        if self.reward_baseline == "hint" and self.site_hint == "none":
            raise ValueError("reward_baseline='hint' measures the reward against the hinted sites: it needs a "
                             "site_hint (e.g. site_hint='kmeans_snapped_best'), or reward_baseline='none'")
        if self.reward_baseline == "hint" and self.agent_reward == "difference":
            raise ValueError("reward_baseline='hint' shifts the team reward, and agent_reward='difference' rewards "
                             "each agent with its marginal contribution instead: use one of them")
        if self.hint_residual_m > 0.0 and self.site_hint == "none":
            raise ValueError(f"hint_residual_m={self.hint_residual_m!r} is a residual around the move onto the hinted "
                             "site: it needs a site_hint (e.g. site_hint='kmeans_snapped'), or hint_residual_m=0")
        if self.hint_restarts != 10 and self.site_hint == "none":
            raise ValueError(f"hint_restarts={self.hint_restarts!r} sets the hint's k-means restarts: it needs a "
                             "site_hint (e.g. site_hint='kmeans_snapped_best'), or hint_restarts=10")
        if self.hint_snap_to_ue and self.hint_residual_m == 0.0:
            raise ValueError("hint_snap_to_ue=True moves the residual's target onto a UE: it needs hint_residual_m > 0 "
                             "(and a site_hint), got hint_residual_m=0.0")
        if self.hint_residual_m > self.area_m:
            raise ValueError(f"hint_residual_m must be in [0, area_m={self.area_m}] m, got {self.hint_residual_m!r}")
        if self.min_separation_m >= self.area_m:
            raise ValueError(f"min_separation_m must be below area_m={self.area_m}, got {self.min_separation_m!r}")
        # Rejection sampling of the initial layout needs room: n discs of radius d_min/2 must fit easily.
        packing = self.n_aebs * math.pi * (self.min_separation_m / (2.0 * self.area_m)) ** 2
        if packing > 0.2:
            raise ValueError(
                f"n_aebs={self.n_aebs} AeBSs at min_separation_m={self.min_separation_m} do not fit in "
                f"area_m={self.area_m}: packing density {packing:.2f} > 0.2"
            )

    # ------------------------------------------------------------------ validation helpers
    def _check_choice(self, name: str, allowed: Any) -> None:
        value = getattr(self, name)
        if not isinstance(value, str):
            raise TypeError(f"{name} must be a str, one of {sorted(allowed)}, got {value!r} ({type(value).__name__})")
        if value not in allowed:
            raise ValueError(f"{name} must be one of {sorted(allowed)}, got {value!r}")

    def _check_int(self, name: str, minimum: int) -> None:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
        if value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value!r}")

    def _check_float(self, name: str, minimum: float | None = None, strict: bool = False) -> None:
        value = getattr(self, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
        if isinstance(value, int):  # a big int would reach numpy as an object array; every float field is a float
            try:
                value = float(value)
            except OverflowError:
                raise ValueError(f"{name} must be finite, got an integer of {len(str(value))} digits") from None
            object.__setattr__(self, name, value)
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
        if minimum is not None and (value <= minimum if strict else value < minimum):
            rel = ">" if strict else ">="
            raise ValueError(f"{name} must be {rel} {minimum}, got {value!r}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def los_params(self) -> tuple[float, float, float, float]:
        """(alpha, beta, eta_los_db, eta_nlos_db) of the scenario."""
        return SCENARIOS[self.scenario]

    @property
    def noise_power_w(self) -> float:
        """Thermal noise over the band plus the noise figure, in W (docs/MODEL.md §1.6)."""
        noise_dbm = self.noise_density_dbm_per_hz + 10.0 * math.log10(self.bandwidth_hz) + self.noise_figure_db
        return 10.0 ** ((noise_dbm - 30.0) / 10.0)

    @property
    def agent_obs_dim(self) -> int:
        """Length of one agent's observation.

        "paper" (docs/MODEL.md §6): 2M, plus M - 1 visibility bits if enabled. "local": own position (2), UE counts
        (sectors x rings), own N_m and rate share (2), M - 1 neighbour slots of (dx, dy, present) (3 each), and with
        a ``site_hint`` the offset to the site twice (4: over the area and over ``max_step_m``, clipped).
        """
        if self.obs_mode == "local":
            hint = SITE_HINT_DIM if self.site_hint != "none" else 0
            return 2 + self.sensing_sectors * self.sensing_rings + 2 + 3 * (self.n_aebs - 1) + hint
        return 2 * self.n_aebs + (self.n_aebs - 1 if self.obs_visibility_bits else 0)

    @property
    def state_dim(self) -> int:
        """Length of the global state: positions (2M), P_m / P_mean (M), N_m / N_UE (M), under ``"ee_qos"`` the
        share of the UEs each AeBS serves below ``min_rate_bps`` (M), then the UE histogram (UE_HISTOGRAM_BINS^2)
        in the "local" mode or with resampled UEs."""
        with_histogram = self.resample_ues or self.obs_mode == "local"
        per_aebs = 5 if self.objective == "ee_qos" else 4
        return per_aebs * self.n_aebs + (UE_HISTOGRAM_BINS**2 if with_histogram else 0)

    @property
    def sensing_ring_edges_m(self) -> tuple[float, ...]:
        """Outer radius of each sensing ring ("local" mode), innermost first; the last is ``sensing_range_m``.

        Rings narrow toward the AeBS (radii grow as (k / rings)^2) so the counts resolve the UEs close enough to
        be served best more finely than the far ones that only say "go that way".
        """
        r = self.sensing_rings
        return tuple(self.sensing_range_m * (k / r) ** 2 for k in range(1, r + 1))

    def replace(self, **changes: Any) -> AeBSConfig:
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The public fields as a plain dict (JSON-serialisable)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AeBSConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown AeBSConfig fields {unknown}; allowed: {sorted(known)}")
        return cls(**data)
