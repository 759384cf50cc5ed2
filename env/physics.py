"""The A2G mmWave system model of docs/MODEL.md §1 (paper Eqs. (1)–(12)) as pure, batched numpy.

Every function broadcasts over arbitrary leading batch dimensions, so one call evaluates many
layouts; nothing loops in Python over UEs, AeBSs or single layouts (a large batch is cut into a few
cache-sized blocks of layouts, see :func:`_evaluate`).

Units: W, Hz, m, s; dB only for path loss; degrees only inside Eq. (3).

Over 500 lines (~520), with one function over 80 (:func:`_evaluate_block`, ~85): Eqs. (1)–(12) are one chain from
the geometry to the EE, and that function runs the whole chain on one block of layouts so that its large (..., M, U)
arrays are computed once and reused in place; cut into pieces, each would hand the next the same arrays.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from env import qos
from env.config import SCENARIOS, AeBSConfig

#: From this many (layouts x M x U) entries on, the association is found without argmax (:func:`_first_argmax`).
_FIRST_ARGMAX_MIN_SIZE = 8_000
#: From this many (layouts x M x U) entries on, the (AeBS, UE) offsets are a matrix product (:func:`_offsets_m`).
_MATMUL_OFFSETS_MIN_SIZE = 8_000
#: Entries (layouts x M x U) per block of a large batch: ~1 MiB per float64 temporary, so the block stays in cache.
_BLOCK_ENTRIES = 1 << 17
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
    # what the users get (env.qos, docs/MODEL.md §10), from ue_rate_bps
    coverage: np.ndarray  #: fraction of UEs at or above config.min_rate_bps
    jain_index: np.ndarray  #: Jain's fairness index of the UE rates, in [1/U, 1]
    median_rate_bps: np.ndarray  #: median UE rate, bit/s
    p5_rate_bps: np.ndarray  #: 5th-percentile UE rate, bit/s
    rate_shortfall: np.ndarray  #: mean relative shortfall below config.min_rate_bps, in [0, 1]


def _config_cache(fn):
    """``functools.lru_cache`` keyed on the config, with a fast path for the config of the previous call.

    Hashing an AeBSConfig hashes all of its fields (about a microsecond); the env passes the same config object
    every step, so an identity check avoids that. Configs are frozen, and the last one is kept referenced, so an
    identity hit is always a correct hit.
    """
    cached = functools.lru_cache(maxsize=64)(fn)
    last: list = [None, None]  # [config, value]

    @functools.wraps(fn)
    def wrapper(config):
        if config is last[0]:
            return last[1]
        value = cached(config)
        last[0], last[1] = config, value
        return value

    wrapper.cache_clear = cached.cache_clear
    return wrapper


@dataclass(frozen=True)
class _Constants:
    """Config-derived constants, folded so the hot path does as few array operations as possible."""

    inv_height_sq_m2: float  # 1 / h^2, so that t^2 = (r / h)^2 = r^2 / h^2 and d^2 = h^2 (1 + t^2)
    los_exp_scale: float  # b * 180/pi, so that exp(-b*theta_deg) = exp(-los_exp_scale * theta_rad)
    los_prefactor: float  # a * exp(a*b) * exp(-b * 90 deg)
    inv_los_prefactor: float  # 1 / los_prefactor
    excess_delta_np: float  # (eta_los - eta_nlos) in nepers of power
    excess_over_prefactor: float  # -excess_delta_np / los_prefactor: -delta P_LoS = this / (1 / prefactor + E)
    gain_const: float  # G_T G_R (c / 4 pi f)^2 10^(-eta_nlos/10): R = P * gain_const * exp(-delta*P_los) / d^2
    noise_w: float
    rate_scale_bps: float  # (1 - tau/T) * B / ln 2, so that rate = eta * rate_scale * ln(1 + sinr)


@_config_cache
def _constants(config: AeBSConfig) -> _Constants:
    alpha, beta, eta_los_db, eta_nlos_db = config.los_params
    wavelength_term = (config.speed_of_light_mps / (4.0 * math.pi * config.carrier_freq_hz)) ** 2
    gains = 10.0 ** ((config.gain_tx_dbi + config.gain_rx_dbi) / 10.0)
    height = config.altitude_m - config.ue_height_m
    los_prefactor = alpha * math.exp(alpha * beta - beta * 90.0)
    excess_delta_np = _DB_TO_NEPER * (eta_los_db - eta_nlos_db)
    return _Constants(
        inv_height_sq_m2=1.0 / height**2,
        los_exp_scale=beta * _RAD_TO_DEG,
        los_prefactor=los_prefactor,
        inv_los_prefactor=1.0 / los_prefactor,
        excess_delta_np=excess_delta_np,
        excess_over_prefactor=-excess_delta_np / los_prefactor,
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
    if v.ndim == 0:
        return p0_w + v2 * (blade_coef + parasite_coef * v) + p1_w / np.sqrt(np.sqrt(1.0 + x * x) + x)
    # The same expression with in-place temporaries (same operations in the same order, so the same bits).
    induced = x * x
    induced += 1.0
    np.sqrt(induced, out=induced)
    induced += x
    np.sqrt(induced, out=induced)
    np.divide(p1_w, induced, out=induced)
    power = np.multiply(v, parasite_coef, out=x)
    power += blade_coef
    power *= v2
    power += p0_w
    power += induced
    return power


@_config_cache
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
@dataclass
class PairArrays:
    """The (..., M, U) arrays of one layout batch, per (AeBS, UE) pair: what the physics and the local observation
    (``env.simulator``) share, computed once per step from the positions ``aebs_xy`` and ``ue_xy`` (kept, so that a
    reader can tell whether they are still those of its simulator).

    ``dx_m``, ``dy_m``: the UE's horizontal offset from the AeBS (UE minus AeBS, m); ``r2_m2`` = dx^2 + dy^2, the
    squared horizontal distance; ``dx2_m2``, ``dy2_m2``: the squares, which live in ``work``, the physics' two scratch
    arrays: they hold only until :func:`_evaluate` runs on these pairs (so few arrays keep a 64-copy step's memory
    small enough to stay in cache).
    """

    aebs_xy: np.ndarray
    ue_xy: np.ndarray
    dx_m: np.ndarray
    dy_m: np.ndarray
    dx2_m2: np.ndarray
    dy2_m2: np.ndarray
    r2_m2: np.ndarray
    work: tuple[np.ndarray, np.ndarray]


def pair_arrays(aebs_xy: np.ndarray, ue_xy: np.ndarray, reuse: PairArrays | None = None) -> PairArrays:
    """:class:`PairArrays` of AeBSs (..., M, 2) and UEs (..., U, 2) (m); the arrays of ``reuse`` are overwritten when
    the shape is the same (a step then allocates no new (..., M, U) arrays: at 64 copies those are 0.5 MB each, and
    returning that memory to the OS and faulting it back in every step cost as much as the arithmetic)."""
    aebs = np.asarray(aebs_xy, dtype=np.float64)
    ue = np.asarray(ue_xy, dtype=np.float64)
    shape = np.broadcast_shapes(aebs.shape[:-2], ue.shape[:-2]) + (aebs.shape[-2], ue.shape[-2])
    if reuse is not None and reuse.dx_m.shape == shape:
        offsets, r2, work = reuse.dx_m.base, reuse.r2_m2, reuse.work
    else:
        offsets, r2 = np.empty((2,) + shape), np.empty(shape)
        work = (np.empty(shape), np.empty(shape))
    dx, dy = _offsets_m(aebs, ue, offsets)
    dx2 = np.multiply(dx, dx, out=work[0])
    dy2 = np.multiply(dy, dy, out=work[1])
    np.add(dx2, dy2, out=r2)
    return PairArrays(aebs, ue, dx, dy, dx2, dy2, r2, work)


def _offsets_m(aebs: np.ndarray, ue: np.ndarray, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(dx, dy) (..., M, U): UE minus AeBS per coordinate, the views ``out[0]`` and ``out[1]`` of ``out`` (2, ..., M, U)
    (new when None).

    From ``_MATMUL_OFFSETS_MIN_SIZE`` entries on as one stacked matrix product [-a, 1] @ [1, u]^T per coordinate:
    each entry is 1 * u - a * 1, exactly the rounded difference u - a (the products are exact), and numpy's
    broadcasting subtraction over the (..., M, 1) and (..., 1, U) views is ~4x slower at 64 copies (below, its
    fewer calls make it the cheaper).
    """
    shape = np.broadcast_shapes(aebs.shape[:-2], ue.shape[:-2]) + (aebs.shape[-2], ue.shape[-2])
    if math.prod(shape) < _MATMUL_OFFSETS_MIN_SIZE:
        if out is None:
            out = np.empty((2,) + shape)
        for c in range(2):  # per coordinate, from contiguous columns: the strided (..., 2) ones are slower
            np.subtract(np.ascontiguousarray(ue[..., c])[..., None, :], np.ascontiguousarray(aebs[..., c])[..., :, None],
                        out=out[c])
        return out[0], out[1]
    ndim = max(aebs.ndim, ue.ndim)  # the lead dimensions of each, left-padded to the same number
    aebs = aebs.reshape((1,) * (ndim - aebs.ndim) + aebs.shape)
    ue = ue.reshape((1,) * (ndim - ue.ndim) + ue.shape)
    left = np.empty((2,) + aebs.shape)  # (2, ..., M, 2): [-a_c, 1]
    left[..., 0] = np.moveaxis(aebs, -1, 0)
    np.negative(left[..., 0], out=left[..., 0])
    left[..., 1] = 1.0
    right = np.empty((2,) + ue.shape[:-2] + (2, ue.shape[-2]))  # (2, ..., 2, U): [1, u_c]
    right[..., 0, :] = 1.0
    right[..., 1, :] = np.moveaxis(ue, -1, 0)
    out = np.matmul(left, right, out=out)  # (2, ..., M, U), the lead dimensions broadcast
    return out[0], out[1]


def _squared_distance_m2(aebs: np.ndarray, ue: np.ndarray) -> np.ndarray:
    """(..., M, U) squared horizontal AeBS-UE distances, a new array (without the rest of :class:`PairArrays`)."""
    dx, dy = _offsets_m(aebs, ue)
    r2 = np.multiply(dx, dx)  # its own array, not a view of the stacked offsets (which are freed)
    dy *= dy
    r2 += dy
    return r2


def received_power_w(aebs_xy: np.ndarray, ue_xy: np.ndarray, tx_power_w: np.ndarray, config: AeBSConfig) -> np.ndarray:
    """R_{m,u} = P_m G_T G_R 10^(-L_{m,u}/10) [W], shape (..., M, U)."""
    r2 = _squared_distance_m2(np.asarray(aebs_xy, dtype=np.float64), np.asarray(ue_xy, dtype=np.float64))
    return _received_power_w(r2, np.asarray(tx_power_w, dtype=np.float64), _constants(config), (r2, None))


def _received_power_w(
    r2_m2: np.ndarray, tx_power_w: np.ndarray, c: _Constants, work: tuple[np.ndarray | None, np.ndarray | None]
) -> np.ndarray:
    """R (..., M, U) [W] from the squared horizontal distances ``r2_m2`` and ``tx_power_w`` (..., M), written into
    ``work[0]`` (which may be ``r2_m2`` itself) with ``work[1]`` as scratch; new arrays where those are None.

    Eq. (4) folded into as few passes over the (..., M, U) arrays as possible, with t = r / h:
    theta = atan2(h, r) = pi/2 - atan(t) (atan is 2.5x cheaper than atan2, and t never divides by zero), so
    exp(-b theta_deg) = exp(-b 90) exp(b' atan(t)) with the first factor folded into the prefactor a';
    -delta P_LoS = -delta / (1 + a' E) = (-delta / a') / (1 / a' + E); d^2 = h^2 (1 + t^2).
    """
    t, den = work
    t = np.multiply(r2_m2, c.inv_height_sq_m2, out=t)  # t^2
    den = np.add(t, 1.0, out=den)  # d^2 / h^2
    np.sqrt(t, out=t)
    np.arctan(t, out=t)
    t *= c.los_exp_scale
    np.exp(t, out=t)  # E
    t += c.inv_los_prefactor
    np.divide(c.excess_over_prefactor, t, out=t)  # -delta P_LoS
    np.exp(t, out=t)  # 10^(-(eta_LoS - eta_NLoS) P_LoS / 10)
    scale = tx_power_w * (c.gain_const * c.inv_height_sq_m2)  # (..., M): P G (c / 4 pi f)^2 10^(-eta_NLoS/10) / h^2
    np.divide(scale[..., None], den, out=den)
    t *= den
    return t


def _first_argmax(values: np.ndarray, maximum: np.ndarray) -> np.ndarray:
    """(..., U) intp: the first index along axis -2 of ``values`` (..., M, U) where it equals ``maximum`` (..., U),
    its maximum there, i.e. ``values.argmax(axis=-2)`` (ties to the lowest index).

    argmax along a middle axis is slow in numpy on big arrays; there this is one comparison, one small-integer
    product and one max: weight M - m where equal (0 elsewhere), and the largest weight is M - (first such m). Below
    ``_FIRST_ARGMAX_MIN_SIZE`` entries argmax itself is cheaper (fewer calls).
    """
    if values.size < _FIRST_ARGMAX_MIN_SIZE:
        return values.argmax(axis=-2)
    n = values.shape[-2]
    small = np.uint8 if n < 256 else np.uint16  # n_aebs <= 1000
    weights = np.arange(n, 0, -1, dtype=small)[:, None]
    equal = np.equal(values, maximum[..., None, :])
    weighted = np.multiply(equal.view(np.uint8) if small is np.uint8 else equal, weights, dtype=small)
    return np.subtract(n, np.maximum.reduce(weighted, axis=-2), dtype=np.intp)


def _geometry(pairs: PairArrays | None) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None:
    """What the physics reads of a step's :class:`PairArrays`: r^2 and the two scratch arrays."""
    return None if pairs is None else (pairs.r2_m2, pairs.work)


def _evaluate(
    aebs_xy: np.ndarray,
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    speed_mps: np.ndarray | None,
    pairs: PairArrays | None = None,
) -> DeploymentMetrics:
    """Unvalidated core of :func:`evaluate_deployment` (the env's hot path calls this, with the step's ``pairs``:
    :func:`pair_arrays` of these positions, whose distances it reads and whose scratch arrays it writes).

    Large batches are evaluated in blocks of about ``_BLOCK_ENTRIES`` (layout, AeBS, UE) entries, so that the
    (..., M, U) temporaries stay in cache; every layout's numbers are the same as when it is evaluated alone.
    """
    aebs = np.asarray(aebs_xy, dtype=np.float64)
    ue = np.asarray(ue_xy, dtype=np.float64)
    if aebs.ndim == 2 and ue.ndim == 2:  # one layout: the env's step
        return _evaluate_block(aebs, ue, tx_power_w, config, speed_mps, _geometry(pairs))
    tx = np.asarray(tx_power_w, dtype=np.float64)
    n_aebs, n_ues = aebs.shape[-2], ue.shape[-2]
    lead = np.broadcast_shapes(aebs.shape[:-2], ue.shape[:-2], tx.shape[:-1])
    if speed_mps is not None:
        lead = np.broadcast_shapes(lead, np.shape(speed_mps)[:-1])
    n_layouts = math.prod(lead)
    per_block = max(1, _BLOCK_ENTRIES // max(1, n_aebs * n_ues))
    if n_layouts <= per_block:
        return _evaluate_block(aebs, ue, tx, config, speed_mps, _geometry(pairs))

    def flat(a: np.ndarray, core: tuple[int, ...]) -> np.ndarray:
        return np.broadcast_to(a, lead + core).reshape((n_layouts,) + core)

    aebs_f = flat(aebs, (n_aebs, 2))
    ue_f = ue if ue.ndim == 2 else flat(ue, (n_ues, 2))
    tx_f = flat(tx, (n_aebs,))
    speed_f = None if speed_mps is None else flat(np.asarray(speed_mps, dtype=np.float64), (n_aebs,))
    if pairs is not None:  # the block's views of the step's arrays
        pair_f = [a.reshape((n_layouts, n_aebs, n_ues)) for a in (pairs.r2_m2, *pairs.work)]
    blocks = []
    for start in range(0, n_layouts, per_block):
        part = slice(start, start + per_block)
        part_geometry = None
        if pairs is not None:
            r2, w0, w1 = (a[part] for a in pair_f)
            part_geometry = (r2, (w0, w1))
        blocks.append(
            _evaluate_block(
                aebs_f[part], ue_f if ue_f.ndim == 2 else ue_f[part], tx_f[part], config,
                None if speed_f is None else speed_f[part], part_geometry,
            )
        )
    fields = {}
    for f in dataclasses.fields(DeploymentMetrics):
        joined = np.concatenate([getattr(b, f.name) for b in blocks])
        fields[f.name] = joined.reshape(lead + joined.shape[1:])
    return DeploymentMetrics(**fields)


def _evaluate_block(
    aebs_xy: np.ndarray,
    ue_xy: np.ndarray,
    tx_power_w: np.ndarray,
    config: AeBSConfig,
    speed_mps: np.ndarray | None,
    geometry: tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None,
) -> DeploymentMetrics:
    """Eqs. (5)–(12) on one block of layouts, all at once; ``geometry``: the squared horizontal distances and the
    two scratch arrays of the step's :class:`PairArrays` (:func:`_geometry`), else computed here."""
    c = _constants(config)
    tx = np.asarray(tx_power_w, dtype=np.float64)
    if geometry is None:
        r2 = _squared_distance_m2(np.asarray(aebs_xy, dtype=np.float64), np.asarray(ue_xy, dtype=np.float64))
        rx = _received_power_w(r2, tx, c, (r2, None))  # (..., M, U)
    else:
        rx = _received_power_w(geometry[0], tx, c, geometry[1])
    lead = rx.shape[:-2]
    n_aebs, n_ues = rx.shape[-2], rx.shape[-1]

    # ufunc.reduce instead of the ndarray methods: same reduction, without the Python-level method wrapper.
    signal = np.maximum.reduce(rx, axis=-2)  # (..., U), the serving power
    association = _first_argmax(rx, signal)  # (..., U); ties -> lowest index

    if lead:
        # One bincount for all layouts: offset each layout's association into its own block of M bins.
        n_layouts = math.prod(lead)
        flat_assoc = association.reshape(n_layouts, n_ues) + (np.arange(n_layouts) * n_aebs)[:, None]
        counts = np.bincount(flat_assoc.ravel(), minlength=n_layouts * n_aebs)
    else:
        flat_assoc = association
        counts = np.bincount(association, minlength=n_aebs)
    ues_per_aebs = counts.reshape(lead + (n_aebs,))

    if config.idle_aebs_transmit:
        total_rx = np.add.reduce(rx, axis=-2)
    else:  # silent idle AeBSs do not interfere; they serve nobody, so the association is unchanged
        total_rx = np.einsum("...mu,...m->...u", rx, (ues_per_aebs > 0).astype(np.float64))
    interference = np.subtract(total_rx, signal, out=total_rx)
    np.maximum(interference, 0.0, out=interference)
    interference += c.noise_w
    sinr = np.divide(signal, interference, out=signal)

    # Resource share per AeBS (M values per layout), then gathered per UE: N_{m(u)} >= 1 wherever it is read.
    n_serving = np.maximum(counts, 1)
    if config.eta_mode == "corrected":
        eta_per_aebs = np.minimum(1.0, config.n_beams / n_serving)
    else:  # printed Eq. (7), kept for comparison (docs/MODEL.md §1.8)
        eta_per_aebs = np.where(config.n_beams <= n_serving, 1.0, config.n_beams / n_serving)
    eta = eta_per_aebs[flat_assoc].reshape(association.shape)
    ue_rate = np.multiply(eta, c.rate_scale_bps, out=eta)
    ue_rate *= np.log1p(sinr)
    capacity = np.add.reduce(ue_rate, axis=-1)

    if config.pc_mode == "per_ue":
        per_aebs_comm = ues_per_aebs * tx
    elif config.pc_mode == "active_beams":
        per_aebs_comm = np.minimum(ues_per_aebs, config.n_beams) * tx
    else:  # per_bs
        per_aebs_comm = np.broadcast_to(tx, ues_per_aebs.shape)
    comm_power = np.add.reduce(per_aebs_comm, axis=-1)

    if speed_mps is None:
        propulsion = np.full(lead, n_aebs * _hover_power_w(config))
    else:
        speed = np.asarray(speed_mps, dtype=np.float64)
        if speed.shape != lead + (n_aebs,):
            speed = np.broadcast_to(speed, lead + (n_aebs,))
        propulsion = np.add.reduce(propulsion_power(speed, config), axis=-1)
    total = comm_power + propulsion
    p5_rate, median_rate = qos.sorted_quantiles(np.sort(ue_rate, axis=-1), (qos.EDGE_QUANTILE, 0.5))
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
        coverage=qos.coverage(ue_rate, config.min_rate_bps),
        jain_index=qos.jain_index(ue_rate),
        median_rate_bps=median_rate,
        p5_rate_bps=p5_rate,
        rate_shortfall=qos.rate_shortfall(ue_rate, config.min_rate_bps),
    )


@_config_cache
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
