"""The A2G mmWave system model of ENV_SPEC.md §1 (paper Eqs. (1)–(12)) as pure, batched numpy.

Every function broadcasts over arbitrary leading batch dimensions, so one call evaluates many
layouts; nothing loops in Python over UEs, AeBSs or layouts.

Units: W, Hz, m, s; dB only for path loss; degrees only inside Eq. (3).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from env.config import SCENARIOS, AeBSConfig

_DB_TO_NEPER = math.log(10.0) / 10.0  # 10^(-x/10) == exp(-_DB_TO_NEPER * x)
_RAD_TO_DEG = 180.0 / math.pi


@dataclass(frozen=True)
class DeploymentMetrics:
    """Eqs. (5)–(12) evaluated for one or many layouts; shapes are the leading batch shape ``(...)`` unless noted."""

    capacity_bps: np.ndarray  #: system capacity, Eq. (8), bit/s
    comm_power_w: np.ndarray  #: communication power summed over AeBSs, Eq. (10), W
    propulsion_power_w: np.ndarray  #: propulsion power summed over AeBSs, Eq. (9), W
    total_power_w: np.ndarray  #: Eq. (11), W (= energy of one 1-s step in J)
    energy_efficiency: np.ndarray  #: Eq. (12), bit/J
    association: np.ndarray  #: (..., U) int, serving AeBS of each UE, Eq. (5)
    sinr: np.ndarray  #: (..., U) linear SINR of each UE, Eq. (5)
    ues_per_aebs: np.ndarray  #: (..., M) int, N_m
    ue_rate_bps: np.ndarray  #: (..., U) per-UE capacity, Eq. (6), bit/s


@dataclass(frozen=True)
class _Constants:
    """Config-derived constants, folded so the hot path does as few array operations as possible."""

    altitude_sq_m2: float
    height_diff_m: float
    los_exp_scale: float  # b * 180/pi, so that exp(-b*theta_deg) = exp(-los_exp_scale * theta_rad)
    los_prefactor: float  # a * exp(a*b) * exp(-b * 90 deg)
    excess_delta_np: float  # (eta_los - eta_nlos) in nepers of power
    gain_const: float  # G_T G_R (c / 4 pi f)^2 10^(-eta_nlos/10): R = P * gain_const * exp(-delta*P_los) / d^2
    noise_w: float
    rate_scale_bps: float  # (1 - tau/T) * B / ln 2, so that rate = eta * rate_scale * ln(1 + sinr)


@functools.lru_cache(maxsize=64)
def _constants(config: AeBSConfig) -> _Constants:
    alpha, beta, eta_los_db, eta_nlos_db = config.los_params
    wavelength_term = (config.speed_of_light_mps / (4.0 * math.pi * config.carrier_freq_hz)) ** 2
    gains = 10.0 ** ((config.gain_tx_dbi + config.gain_rx_dbi) / 10.0)
    height = config.altitude_m - config.ue_height_m
    return _Constants(
        altitude_sq_m2=height**2,
        height_diff_m=height,
        los_exp_scale=beta * _RAD_TO_DEG,
        los_prefactor=alpha * math.exp(alpha * beta - beta * 90.0),
        excess_delta_np=_DB_TO_NEPER * (eta_los_db - eta_nlos_db),
        gain_const=gains * wavelength_term * 10.0 ** (-eta_nlos_db / 10.0),
        noise_w=config.noise_power_w,
        rate_scale_bps=(1.0 - config.pilot_ratio) * config.bandwidth_hz / math.log(2.0),
    )


# ---------------------------------------------------------------------------------------------- Eqs. (1)–(4)
def free_space_path_loss_db(distance_3d_m: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """Eq. (1)/(2) free-space term: 20 log10(4 pi f_c d / c) [dB]."""
    d = np.asarray(distance_3d_m, dtype=np.float64)
    return 20.0 * np.log10(4.0 * math.pi * config.carrier_freq_hz * d / config.speed_of_light_mps)


def los_probability(elevation_deg: np.ndarray, scenario: str | AeBSConfig) -> np.ndarray:
    """Eq. (3), Al-Hourani's S-curve 1 / (1 + a exp(-b (theta - a))) with theta in degrees."""
    name = scenario.scenario if isinstance(scenario, AeBSConfig) else scenario
    if name not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {name!r}")
    alpha, beta, _, _ = SCENARIOS[name]
    theta = np.asarray(elevation_deg, dtype=np.float64)
    return 1.0 / (1.0 + alpha * np.exp(-beta * (theta - alpha)))


def elevation_deg(horizontal_m: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """Elevation angle of the AeBS seen from the UE, in degrees (90 directly overhead)."""
    return _RAD_TO_DEG * np.arctan2(config.altitude_m - config.ue_height_m, np.asarray(horizontal_m, np.float64))


def mean_path_loss_db(distance_3d_m: np.ndarray, elevation_deg: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """Eq. (4): L_FS + P_LoS eta_LoS + (1 - P_LoS) eta_NLoS [dB], averaged in dB as in Al-Hourani."""
    _, _, eta_los_db, eta_nlos_db = config.los_params
    p_los = los_probability(elevation_deg, config.scenario)
    return free_space_path_loss_db(distance_3d_m, config) + p_los * eta_los_db + (1.0 - p_los) * eta_nlos_db


# ---------------------------------------------------------------------------------------------- Eq. (9)
def propulsion_power(speed_mps: np.ndarray, config: AeBSConfig | None = None) -> np.ndarray:
    """Eq. (9), rotary-wing propulsion power [W] at horizontal speed V [m/s] (Zeng, Xu, Zhang 2019 form).

    The induced term uses the stable form P1 / sqrt(sqrt(1 + x^2) + x), x = V^2 / (2 v0^2).
    ``config`` supplies Table 1's rotor constants (default: the paper's).
    """
    p0_w, blade_coef, x_coef, p1_w, parasite_coef = _propulsion_constants(config or _DEFAULT_CONFIG)
    v = np.asarray(speed_mps, dtype=np.float64)
    v2 = v * v
    x = v2 * x_coef
    return p0_w + v2 * (blade_coef + parasite_coef * v) + p1_w / np.sqrt(np.sqrt(1.0 + x * x) + x)


@functools.lru_cache(maxsize=64)
def _propulsion_constants(cfg: AeBSConfig) -> tuple[float, float, float, float, float]:
    """(P0, 3 P0 / U_t^2, 1 / (2 v0^2), P1, d0 rho s A / 2) of Eq. (9)."""
    return (
        cfg.blade_profile_power_w,
        3.0 * cfg.blade_profile_power_w / cfg.tip_speed_mps**2,
        1.0 / (2.0 * cfg.mean_induced_speed_mps**2),
        cfg.induced_power_w,
        0.5 * cfg.fuselage_drag_ratio * cfg.air_density_kg_m3 * cfg.rotor_solidity * cfg.rotor_disc_area_m2,
    )


_DEFAULT_CONFIG = AeBSConfig()


# ---------------------------------------------------------------------------------------------- Eqs. (5)–(12)
def received_power_w(aebs_xy: np.ndarray, ue_xy: np.ndarray, tx_power_w: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """R_{m,u} = P_m G_T G_R 10^(-L_{m,u}/10) [W], shape (..., M, U)."""
    c = _constants(config)
    aebs = np.asarray(aebs_xy, dtype=np.float64)
    ue = np.asarray(ue_xy, dtype=np.float64)
    dx = aebs[..., :, None, 0] - ue[..., None, :, 0]
    dy = aebs[..., :, None, 1] - ue[..., None, :, 1]
    r2 = dx * dx
    r2 += dy * dy
    d2 = r2 + c.altitude_sq_m2
    # theta = atan2(h, r) = pi/2 - atan(r/h); atan is 2.5x cheaper than atan2 and r/h never divides by zero.
    # exp(-b theta_deg) = exp(-b pi/2 [deg]) * exp(b atan(r/h) [deg]); the first factor is folded into a constant.
    t = np.sqrt(r2, out=r2)
    t *= 1.0 / c.height_diff_m
    np.arctan(t, out=t)
    t *= c.los_exp_scale
    np.exp(t, out=t)
    t *= c.los_prefactor
    t += 1.0
    np.reciprocal(t, out=t)  # P_LoS
    t *= -c.excess_delta_np
    np.exp(t, out=t)
    t /= d2
    t *= np.asarray(tx_power_w, dtype=np.float64)[..., :, None] * c.gain_const
    return t


def _evaluate(
    aebs_xy: np.ndarray,
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    speed_mps: np.ndarray | None,
) -> DeploymentMetrics:
    """Unvalidated core of :func:`evaluate_deployment` (the env's hot path calls this)."""
    c = _constants(config)
    tx = np.asarray(tx_power_w, dtype=np.float64)
    rx = received_power_w(aebs_xy, ue_xy, tx, config)  # (..., M, U)
    lead = rx.shape[:-2]
    n_aebs, n_ues = rx.shape[-2], rx.shape[-1]

    association = np.argmax(rx, axis=-2)  # (..., U); ties -> lowest index, as argmax
    signal = rx.max(axis=-2)  # equals rx at the association, and is cheaper than a gather

    n_layouts = math.prod(lead)
    # One bincount for all layouts: offset each layout's association into its own block of M bins.
    flat_assoc = association.reshape(n_layouts, n_ues)
    if n_layouts > 1:
        flat_assoc = flat_assoc + (np.arange(n_layouts) * n_aebs)[:, None]
    counts = np.bincount(flat_assoc.ravel(), minlength=n_layouts * n_aebs)
    ues_per_aebs = counts.reshape(lead + (n_aebs,))

    if config.idle_aebs_transmit:
        total_rx = rx.sum(axis=-2)
    else:  # silent idle AeBSs do not interfere; they serve nobody, so the association is unchanged
        total_rx = np.einsum("...mu,...m->...u", rx, (ues_per_aebs > 0).astype(np.float64))
    interference = np.maximum(total_rx - signal, 0.0)
    sinr = signal / (interference + c.noise_w)

    n_serving = counts[flat_assoc].reshape(association.shape).astype(np.float64)  # N_{m(u)} >= 1
    if config.eta_mode == "corrected":
        eta = np.minimum(1.0, config.n_beams / n_serving)
    else:  # printed Eq. (7), kept for comparison (ENV_SPEC §1.8)
        eta = np.where(config.n_beams <= n_serving, 1.0, config.n_beams / n_serving)
    ue_rate = eta * c.rate_scale_bps * np.log1p(sinr)
    capacity = ue_rate.sum(axis=-1)

    if config.pc_mode == "per_ue":
        per_aebs_comm = ues_per_aebs * tx
    elif config.pc_mode == "active_beams":
        per_aebs_comm = np.minimum(ues_per_aebs, config.n_beams) * tx
    else:  # per_bs
        per_aebs_comm = np.broadcast_to(tx, ues_per_aebs.shape)
    comm_power = per_aebs_comm.sum(axis=-1)

    if speed_mps is None:
        propulsion = np.full(lead, n_aebs * _hover_power_w(config))
    else:
        speed = np.asarray(speed_mps, dtype=np.float64)
        if speed.shape != lead + (n_aebs,):
            speed = np.broadcast_to(speed, lead + (n_aebs,))
        propulsion = propulsion_power(speed, config).sum(axis=-1)
    total = comm_power + propulsion
    return DeploymentMetrics(
        capacity_bps=capacity,
        comm_power_w=comm_power,
        propulsion_power_w=propulsion,
        total_power_w=total,
        energy_efficiency=capacity / total,
        association=association,
        sinr=sinr,
        ues_per_aebs=ues_per_aebs,
        ue_rate_bps=ue_rate,
    )


@functools.lru_cache(maxsize=64)
def _hover_power_w(config: AeBSConfig) -> float:
    return float(propulsion_power(0.0, config))


def evaluate_deployment(
    aebs_xy: np.ndarray,
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    speed_mps: np.ndarray | None = None,
) -> DeploymentMetrics:
    """Evaluate Eqs. (1)–(12) for one or many AeBS layouts.

    Args:
        aebs_xy: (..., M, 2) AeBS horizontal positions in m.
        ue_xy: (U, 2) or (..., U, 2) UE positions in m (broadcast against the layouts).
        tx_power_w: (..., M) transmit power of each AeBS in W.
        config: the model parameters.
        speed_mps: (..., M) horizontal speed of each AeBS in m/s, or None to hover (V = 0).

    Returns:
        :class:`DeploymentMetrics` with one value per layout.

    Raises:
        ValueError: on a shape mismatch or a non-finite / negative input.
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    aebs = _as_float_array("aebs_xy", aebs_xy, min_ndim=2, last=2)
    ue = _as_float_array("ue_xy", ue_xy, min_ndim=2, last=2)
    tx = _as_float_array("tx_power_w", tx_power_w, min_ndim=1, last=aebs.shape[-2])
    if np.any(tx < 0):
        raise ValueError("tx_power_w must be >= 0 W")
    try:
        np.broadcast_shapes(aebs.shape[:-2], ue.shape[:-2], tx.shape[:-1])
    except ValueError as exc:
        raise ValueError(
            f"batch shapes do not broadcast: aebs_xy {aebs.shape}, ue_xy {ue.shape}, tx_power_w {tx.shape}"
        ) from exc
    lead = np.broadcast_shapes(aebs.shape[:-2], ue.shape[:-2], tx.shape[:-1])
    aebs = np.broadcast_to(aebs, lead + aebs.shape[-2:])
    speed = None
    if speed_mps is not None:
        speed = _as_float_array("speed_mps", speed_mps, min_ndim=1, last=aebs.shape[-2])
        if np.any(speed < 0):
            raise ValueError("speed_mps must be >= 0 m/s")
    return _evaluate(aebs, ue, tx, config, speed)


def _as_float_array(name: str, value: object, min_ndim: int, last: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim < min_ndim or arr.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}) with ndim >= {min_ndim}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr
