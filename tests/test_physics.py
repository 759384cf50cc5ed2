"""Physics of docs/MODEL.md §1 (Eqs. (1)–(12)): the unit values of §7, hand-computed SINR / association /
resource share, batching, the model variants, input validation, the magnitudes of §3 and the trends of §4.

Hand computations in this file follow the spec text literally (log10, atan2 in degrees, 10**(-L/10)) and
deliberately share no code with env/physics.py beyond the function under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from env import SCENARIOS, AeBSConfig
from env.physics import (
    _first_argmax,
    evaluate_deployment,
    free_space_path_loss_db,
    los_probability,
    mean_path_loss_db,
    pair_arrays,
    propulsion_power,
    received_power_w,
)
from env.references import kmeans_layout
from env.sampling import sample_tx_power, sample_ues

CFG = AeBSConfig()
H = 20.0  # altitude of every AeBS, m (docs/MODEL.md §1.1)


# ============================================================================================== hand model of §1
def hand_received_power(aebs_xy, ue_xy, tx_w, cfg: AeBSConfig) -> np.ndarray:
    """R_{m,u} = P_m G_T G_R 10^(-L/10), L from Eqs. (1)–(4) written out literally; shape (M, U)."""
    alpha, beta, eta_los, eta_nlos = SCENARIOS[cfg.scenario]
    aebs_xy, ue_xy = np.asarray(aebs_xy, float), np.asarray(ue_xy, float)
    r = np.hypot(aebs_xy[:, None, 0] - ue_xy[None, :, 0], aebs_xy[:, None, 1] - ue_xy[None, :, 1])
    h = cfg.altitude_m - cfg.ue_height_m
    d = np.sqrt(r**2 + h**2)
    theta_deg = np.degrees(np.arctan2(h, r))
    p_los = 1.0 / (1.0 + alpha * np.exp(-beta * (theta_deg - alpha)))
    fspl = 20.0 * np.log10(4.0 * math.pi * cfg.carrier_freq_hz * d / cfg.speed_of_light_mps)
    loss_db = fspl + p_los * eta_los + (1.0 - p_los) * eta_nlos
    gains = 10.0 ** ((cfg.gain_tx_dbi + cfg.gain_rx_dbi) / 10.0)
    return np.asarray(tx_w, float)[:, None] * gains * 10.0 ** (-loss_db / 10.0)


def hand_noise_w(cfg: AeBSConfig) -> float:
    return 10.0 ** ((-174.0 + 10.0 * math.log10(cfg.bandwidth_hz) + cfg.noise_figure_db - 30.0) / 10.0)


def hand_propulsion(v) -> np.ndarray:
    """Eq. (9) in the printed (unstable) form with Table 1 values."""
    v = np.asarray(v, float)
    p0, p1, ut, v0, d0, rho, s, a = 112.203, 10.574, 60.0, 2.486, 0.5, 1.225, 0.0832, 0.2827
    induced = p1 * np.sqrt(np.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v**2 / (2.0 * v0**2))
    return p0 * (1.0 + 3.0 * v**2 / ut**2) + induced + 0.5 * d0 * rho * s * a * v**3


def cluster_layout():
    """AeBS 0 at (500, 500) with 10 UEs right below it, AeBS 1 at (1500, 1500) with 3 UEs, AeBS 2 idle in a corner."""
    aebs = np.array([[500.0, 500.0], [1500.0, 1500.0], [1990.0, 10.0]])
    offsets = np.linspace(-4.0, 4.0, 10)
    ues0 = np.stack([500.0 + offsets, 500.0 - offsets], axis=1)
    ues1 = np.array([[1500.0, 1500.0], [1502.0, 1499.0], [1497.0, 1503.0]])
    tx = np.array([20.0, 18.0, 22.0])
    return aebs, np.concatenate([ues0, ues1]), tx


def rate_factor(metrics, cfg: AeBSConfig) -> np.ndarray:
    """eta_u recovered from Eq. (6): rate / ((1 - tau/T) B log2(1 + SINR))."""
    return metrics.ue_rate_bps / ((1.0 - cfg.pilot_ratio) * cfg.bandwidth_hz * np.log2(1.0 + metrics.sinr))


# ============================================================================================== §7 unit values
def test_noise_power_is_minus_92_239_dbm():
    noise_dbm = 10.0 * math.log10(CFG.noise_power_w) + 30.0
    assert round(noise_dbm, 3) == -92.239
    assert CFG.noise_power_w == pytest.approx(5.97e-13, rel=1e-3)
    assert CFG.replace(noise_figure_db=7.0).noise_power_w == pytest.approx(CFG.noise_power_w * 10**0.7, rel=1e-12)


@pytest.mark.parametrize(
    ("speed", "expected", "decimals"),
    [(0.0, 122.777, 3), (34.0, 504.18, 2), (100.0, 8250.69, 2)],
)
def test_propulsion_unit_values(speed, expected, decimals):
    assert round(float(propulsion_power(speed)), decimals) == expected


@pytest.mark.parametrize(
    ("speed", "expected", "decimals"),
    [(0.0, 122.777, 3), (4.19, 120.33, 2), (20.0, 208.5, 1), (28.28, 350.8, 1), (34.0, 504.2, 1),
     (50.0, 1246.9, 1), (100.0, 8250.7, 1), (141.42, 22356.0, 0)],
)
def test_propulsion_table_of_section_1_10(speed, expected, decimals):
    assert round(float(propulsion_power(speed)), decimals) == expected


def test_propulsion_matches_printed_formula_and_has_its_minimum_near_4_19():
    v = np.linspace(0.0, 60.0, 601)
    np.testing.assert_allclose(propulsion_power(v), hand_propulsion(v), rtol=1e-9)
    fine = np.linspace(0.0, 10.0, 10001)
    assert fine[np.argmin(propulsion_power(fine))] == pytest.approx(4.19, abs=0.01)
    assert propulsion_power(fine).shape == fine.shape
    # monotone above the minimum: flying faster costs more
    assert np.all(np.diff(propulsion_power(np.linspace(5.0, 150.0, 300))) > 0)


def test_propulsion_uses_the_config_rotor_constants():
    heavy = CFG.replace(blade_profile_power_w=200.0)
    assert float(propulsion_power(0.0, heavy)) == pytest.approx(200.0 + 10.574, rel=1e-12)


@pytest.mark.parametrize(
    ("scenario", "expected"), [("urban", 119.87), ("suburban", 107.17), ("highrise_urban", 135.83)]
)
def test_path_loss_at_100_m(scenario, expected):
    cfg = CFG.replace(scenario=scenario)
    d = math.hypot(100.0, H)
    theta = math.degrees(math.atan2(H, 100.0))
    assert round(float(mean_path_loss_db(d, theta, cfg)), 2) == expected


def test_los_probability_at_45_degrees_urban():
    assert round(float(los_probability(45.0, "urban")), 3) == 0.968
    assert float(los_probability(45.0, CFG)) == float(los_probability(45.0, "urban"))
    with pytest.raises(ValueError, match="scenario"):
        los_probability(45.0, "martian")


# The spec prints d = 102.0 m and 500.4 m: those are sqrt(100^2 + 20^2) = 101.98 m and sqrt(500^2 + 20^2) = 500.40 m
# rounded. At exactly 102.0 m the loss is 102.156 dB, which rounds to 102.16, so the check uses the exact distances.
@pytest.mark.parametrize(
    ("distance", "expected"), [(20.0, 88.00), (math.hypot(100.0, H), 102.15), (math.hypot(500.0, H), 115.97)]
)
def test_free_space_path_loss_check_values(distance, expected):
    assert round(float(free_space_path_loss_db(distance, CFG)), 2) == expected
    # log10, not ln: the natural-log reading would be 2.3x smaller
    assert float(free_space_path_loss_db(distance, CFG)) == pytest.approx(
        20.0 * math.log10(4.0 * math.pi * 30e9 * distance / 3e8), rel=1e-12
    )


# r (m): (P_LoS suburban, urban, dense urban, high-rise, L urban dB), docs/MODEL.md §1.3
LOS_TABLE = {
    0.0: (1.000, 1.000, 0.998, 0.848, 89.01),
    20.0: (1.000, 0.968, 0.756, 0.132, 92.63),
    50.0: (0.997, 0.423, 0.194, 0.023, 108.58),
    100.0: (0.765, 0.120, 0.071, 0.010, 119.87),
    200.0: (0.227, 0.053, 0.039, 0.007, 127.04),
    500.0: (0.063, 0.031, 0.027, 0.005, 135.38),
}


@pytest.mark.parametrize("r", sorted(LOS_TABLE))
def test_los_table_of_section_1_3(r):
    theta = math.degrees(math.atan2(H, r))
    *p_expected, loss_expected = LOS_TABLE[r]
    for scenario, expected in zip(("suburban", "urban", "dense_urban", "highrise_urban"), p_expected):
        assert round(float(los_probability(theta, scenario)), 3) == expected, scenario
    assert round(float(mean_path_loss_db(math.hypot(r, H), theta, CFG)), 2) == loss_expected


def test_elevation_is_in_degrees_not_radians():
    # theta = 21.8 deg at 50 m: in radians (0.38) P_LoS would be ~0 everywhere
    assert float(los_probability(math.degrees(math.atan2(H, 50.0)), "urban")) > 0.4


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_received_power_matches_db_formula(scenario):
    cfg = CFG.replace(scenario=scenario, gain_tx_dbi=3.0, gain_rx_dbi=7.0, ue_height_m=1.5)
    rng = np.random.default_rng(1)
    aebs = rng.uniform(0.0, 2000.0, (6, 2))
    ue = np.concatenate([rng.uniform(0.0, 2000.0, (40, 2)), aebs[:2]])  # two UEs exactly below an AeBS
    tx = rng.uniform(5.0, 30.0, 6)
    r = np.hypot(aebs[:, None, 0] - ue[None, :, 0], aebs[:, None, 1] - ue[None, :, 1])
    h = cfg.altitude_m - cfg.ue_height_m
    loss_db = mean_path_loss_db(np.sqrt(r**2 + h**2), np.degrees(np.arctan2(h, r)), cfg)
    expected = tx[:, None] * 10.0 ** ((3.0 + 7.0) / 10.0) * 10.0 ** (-loss_db / 10.0)
    np.testing.assert_allclose(received_power_w(aebs, ue, tx, cfg), expected, rtol=1e-12)
    np.testing.assert_allclose(received_power_w(aebs, ue, tx, cfg), hand_received_power(aebs, ue, tx, cfg), rtol=1e-12)


# ============================================================================================== Eqs. (5)–(8)
def test_eta_corrected_on_constructed_layout():
    aebs, ue, tx = cluster_layout()
    cfg = CFG.replace(n_aebs=3, n_ues=13, n_beams=4)
    m = evaluate_deployment(aebs, ue, tx, cfg)
    np.testing.assert_array_equal(m.ues_per_aebs, [10, 3, 0])
    np.testing.assert_array_equal(m.association, [0] * 10 + [1] * 3)
    eta = rate_factor(m, cfg)
    np.testing.assert_allclose(eta[:10], 0.4, rtol=1e-12)  # eta(N_b = 4, N_m = 10) = 0.4
    np.testing.assert_allclose(eta[10:], 1.0, rtol=1e-12)  # eta(N_b = 4, N_m = 3) = 1
    assert float(m.capacity_bps) == pytest.approx(float(m.ue_rate_bps.sum()), rel=1e-12)


def test_eta_literal_gives_the_inverted_values():
    aebs, ue, tx = cluster_layout()
    cfg = CFG.replace(n_aebs=3, n_ues=13, n_beams=4, eta_mode="literal")
    eta = rate_factor(evaluate_deployment(aebs, ue, tx, cfg), cfg)
    np.testing.assert_allclose(eta[:10], 1.0, rtol=1e-12)  # printed Eq. (7): N_b <= N_u -> 1
    np.testing.assert_allclose(eta[10:], 4.0 / 3.0, rtol=1e-12)  # N_b > N_u -> N_b / N_u > 1


@pytest.mark.parametrize(
    ("pc_mode", "per_aebs_factor"),
    [("per_ue", [10, 3, 0]), ("active_beams", [4, 3, 0]), ("per_bs", [1, 1, 1])],
)
def test_pc_modes_by_hand(pc_mode, per_aebs_factor):
    aebs, ue, tx = cluster_layout()
    cfg = CFG.replace(n_aebs=3, n_ues=13, n_beams=4, pc_mode=pc_mode)
    speed = np.array([0.0, 10.0, 34.0])
    m = evaluate_deployment(aebs, ue, tx, cfg, speed_mps=speed)
    comm = float(np.dot(per_aebs_factor, tx))
    propulsion = float(hand_propulsion(speed).sum())
    assert float(m.comm_power_w) == pytest.approx(comm, rel=1e-12)
    assert float(m.propulsion_power_w) == pytest.approx(propulsion, rel=1e-9)
    assert float(m.total_power_w) == pytest.approx(comm + propulsion, rel=1e-9)
    assert float(m.energy_efficiency) == pytest.approx(float(m.capacity_bps) / (comm + propulsion), rel=1e-9)


def test_hover_is_speed_zero():
    aebs, ue, tx = cluster_layout()
    cfg = CFG.replace(n_aebs=3, n_ues=13)
    hover = evaluate_deployment(aebs, ue, tx, cfg)
    zero = evaluate_deployment(aebs, ue, tx, cfg, speed_mps=np.zeros(3))
    assert float(hover.propulsion_power_w) == pytest.approx(3 * 122.777, abs=1e-3)
    assert float(hover.total_power_w) == pytest.approx(float(zero.total_power_w), rel=1e-12)


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_association_is_argmax_sinr_computed_by_hand(scenario, seed):
    cfg = CFG.replace(scenario=scenario, n_aebs=8, n_ues=60)
    rng = np.random.default_rng(seed)
    ue = sample_ues(cfg, rng)
    tx = sample_tx_power(cfg, rng)
    aebs = rng.uniform(0.0, 2000.0, (8, 2))
    m = evaluate_deployment(aebs, ue, tx, cfg)
    rx = hand_received_power(aebs, ue, tx, cfg)  # (M, U)
    total = rx.sum(axis=0)
    sinr_all = rx / (total[None, :] - rx + hand_noise_w(cfg))  # SINR of every candidate AeBS
    np.testing.assert_array_equal(m.association, np.argmax(sinr_all, axis=0))
    np.testing.assert_array_equal(m.association, np.argmax(rx, axis=0))  # strongest signal == largest SINR
    np.testing.assert_allclose(m.sinr, sinr_all.max(axis=0), rtol=1e-9)
    np.testing.assert_array_equal(m.ues_per_aebs, np.bincount(m.association, minlength=8))
    n_serv = m.ues_per_aebs[m.association]
    rate = np.minimum(1.0, cfg.n_beams / n_serv) * (1 - 2e-4) * 150e6 * np.log2(1.0 + sinr_all.max(axis=0))
    np.testing.assert_allclose(m.ue_rate_bps, rate, rtol=1e-9)
    np.testing.assert_allclose(m.capacity_bps, rate.sum(), rtol=1e-9)
    np.testing.assert_allclose(m.comm_power_w, np.dot(m.ues_per_aebs, tx), rtol=1e-12)


def test_ties_go_to_the_lowest_index():
    aebs = np.array([[300.0, 300.0], [900.0, 900.0], [900.0, 900.0]])
    ue = np.array([[900.0, 905.0], [300.0, 300.0]])
    m = evaluate_deployment(aebs, ue, np.full(3, 20.0), CFG.replace(n_aebs=3, n_ues=2))
    np.testing.assert_array_equal(m.association, [1, 0])
    np.testing.assert_array_equal(m.ues_per_aebs, [1, 1, 0])


def test_idle_aebs_silent_removes_their_interference():
    aebs, ue, tx = cluster_layout()
    loud = CFG.replace(n_aebs=3, n_ues=13)
    quiet = loud.replace(idle_aebs_transmit=False)
    m_loud = evaluate_deployment(aebs, ue, tx, loud)
    m_quiet = evaluate_deployment(aebs, ue, tx, quiet)
    np.testing.assert_array_equal(m_loud.association, m_quiet.association)
    assert m_loud.ues_per_aebs[2] == 0
    rx = hand_received_power(aebs, ue, tx, loud)
    noise = hand_noise_w(loud)
    signal = rx[m_loud.association, np.arange(13)]
    np.testing.assert_allclose(m_loud.sinr, signal / (rx.sum(axis=0) - signal + noise), rtol=1e-9)
    np.testing.assert_allclose(m_quiet.sinr, signal / (rx[:2].sum(axis=0) - signal + noise), rtol=1e-9)
    assert np.all(m_quiet.sinr > m_loud.sinr)
    assert float(m_quiet.capacity_bps) > float(m_loud.capacity_bps)


def test_antenna_gains_multiply_interferers_too():
    # Gains shift signal and interference alike: only the noise term sees them (docs/MODEL.md §1.5).
    aebs, ue, tx = cluster_layout()
    cfg = CFG.replace(n_aebs=3, n_ues=13)
    boosted = cfg.replace(gain_tx_dbi=10.0, gain_rx_dbi=10.0)
    plain = evaluate_deployment(aebs, ue, tx, cfg.replace(noise_figure_db=20.0))
    gained = evaluate_deployment(aebs, ue, tx, boosted.replace(noise_figure_db=40.0))
    np.testing.assert_allclose(plain.sinr, gained.sinr, rtol=1e-9)


# ============================================================================================== batching
def test_batched_and_single_layout_evaluation_agree_exactly():
    cfg = CFG.replace(n_aebs=7, n_ues=50)
    rng = np.random.default_rng(3)
    n = 9
    aebs = rng.uniform(0.0, 2000.0, (n, 7, 2))
    ue = rng.uniform(0.0, 2000.0, (50, 2))
    ue_batch = rng.uniform(0.0, 2000.0, (n, 50, 2))
    tx = rng.uniform(10.0, 30.0, (n, 7))
    speed = rng.uniform(0.0, 50.0, (n, 7))
    fields = ("capacity_bps", "comm_power_w", "propulsion_power_w", "total_power_w", "energy_efficiency",
              "association", "sinr", "ues_per_aebs", "ue_rate_bps")
    for ues, per_layout_ue in ((ue, lambda i: ue), (ue_batch, lambda i: ue_batch[i])):
        batched = evaluate_deployment(aebs, ues, tx, cfg, speed_mps=speed)
        assert batched.capacity_bps.shape == (n,)
        assert batched.association.shape == (n, 50) and batched.ues_per_aebs.shape == (n, 7)
        for i in range(n):
            single = evaluate_deployment(aebs[i], per_layout_ue(i), tx[i], cfg, speed_mps=speed[i])
            for name in fields:
                np.testing.assert_array_equal(getattr(batched, name)[i], getattr(single, name), err_msg=name)


def test_large_batches_are_blocked_without_changing_any_layout():
    # 10 x 100 entries per layout: 300 layouts span three evaluation blocks; coincident AeBSs with equal powers
    # exercise the association's tie rule.
    cfg = CFG
    rng = np.random.default_rng(8)
    aebs = rng.uniform(0.0, 2000.0, (20, 15, 10, 2))
    aebs[:, :5, 1] = aebs[:, :5, 0]
    ue = rng.uniform(0.0, 2000.0, (15, 100, 2))
    tx = rng.uniform(10.0, 30.0, (20, 15, 10))
    tx[:, :5, 1] = tx[:, :5, 0]
    speed = rng.uniform(0.0, 60.0, (20, 15, 10))
    batched = evaluate_deployment(aebs, ue, tx, cfg, speed_mps=speed)
    assert batched.sinr.shape == (20, 15, 100) and batched.ues_per_aebs.shape == (20, 15, 10)
    assert not np.any(batched.association[:, :5] == 1)  # ties go to AeBS 0
    for i in range(0, 20, 3):
        for j in range(15):
            single = evaluate_deployment(aebs[i, j], ue[j], tx[i, j], cfg, speed_mps=speed[i, j])
            for name in ("energy_efficiency", "association", "sinr", "ues_per_aebs", "ue_rate_bps", "total_power_w"):
                np.testing.assert_array_equal(getattr(batched, name)[i, j], getattr(single, name), err_msg=name)
    shared_ue = evaluate_deployment(aebs, ue[0], tx, cfg)
    assert shared_ue.capacity_bps.shape == (20, 15)
    np.testing.assert_array_equal(
        shared_ue.sinr[7, 3], evaluate_deployment(aebs[7, 3], ue[0], tx[7, 3], cfg).sinr
    )


def test_results_follow_the_config_of_each_call():
    aebs, ue, tx = cluster_layout()
    urban, highrise = CFG.replace(n_aebs=3, n_ues=13), CFG.replace(n_aebs=3, n_ues=13, scenario="highrise_urban")
    first = [float(evaluate_deployment(aebs, ue, tx, c).capacity_bps) for c in (urban, highrise)]
    again = [float(evaluate_deployment(aebs, ue, tx, c).capacity_bps) for c in (highrise, urban, AeBSConfig(n_aebs=3))]
    assert first[0] != first[1]
    assert again == [first[1], first[0], first[0]]


def test_batch_dims_broadcast():
    cfg = CFG.replace(n_aebs=4, n_ues=20)
    rng = np.random.default_rng(4)
    aebs = rng.uniform(0.0, 2000.0, (3, 1, 4, 2))
    ue = rng.uniform(0.0, 2000.0, (2, 20, 2))
    tx = np.full(4, 20.0)
    m = evaluate_deployment(aebs, ue, tx, cfg)
    assert m.capacity_bps.shape == (3, 2)
    assert m.sinr.shape == (3, 2, 20)
    single = evaluate_deployment(aebs[2, 0], ue[1], tx, cfg)
    assert float(m.energy_efficiency[2, 1]) == float(single.energy_efficiency)
    hover = evaluate_deployment(aebs, ue, tx, cfg)
    np.testing.assert_array_equal(hover.propulsion_power_w, np.full((3, 2), 4 * float(propulsion_power(0.0))))


def test_association_dtype_and_shapes():
    aebs, ue, tx = cluster_layout()
    m = evaluate_deployment(aebs, ue, tx, CFG.replace(n_aebs=3, n_ues=13))
    assert np.issubdtype(m.association.dtype, np.integer)
    assert np.issubdtype(m.ues_per_aebs.dtype, np.integer)
    assert np.shape(m.capacity_bps) == () and m.sinr.shape == (13,)


# ============================================================================================== validation
def _ok_inputs():
    aebs, ue, tx = cluster_layout()
    return aebs, ue, tx, CFG.replace(n_aebs=3, n_ues=13)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda a, u, t: (a[:, :1], u, t),  # aebs_xy last dim 1
        lambda a, u, t: (a[0], u, t),  # aebs_xy 1-D
        lambda a, u, t: (a, u[:, :1], t),  # ue_xy last dim 1
        lambda a, u, t: (a, u[0], t),  # ue_xy 1-D
        lambda a, u, t: (a, u, t[:2]),  # tx_power_w length != M
        lambda a, u, t: (a, u, np.stack([t, t])[..., None]),  # tx_power_w last dim 1
        lambda a, u, t: (np.stack([a, a]), np.stack([u, u, u]), t),  # batch dims 2 vs 3 do not broadcast
        lambda a, u, t: (np.where(a == 500.0, np.nan, a), u, t),  # NaN position
        lambda a, u, t: (a, np.where(u == 1500.0, np.inf, u), t),  # inf UE position
        lambda a, u, t: (a, u, np.array([20.0, np.nan, 20.0])),  # NaN power
        lambda a, u, t: (a, u, np.array([20.0, -1.0, 20.0])),  # negative power
    ],
)
def test_evaluate_deployment_rejects_bad_inputs(mutate):
    aebs, ue, tx, cfg = _ok_inputs()
    bad = mutate(aebs, ue, tx)
    with pytest.raises(ValueError):
        evaluate_deployment(*bad, cfg)


@pytest.mark.parametrize("speed", [np.array([1.0, -2.0, 0.0]), np.array([1.0, np.nan, 0.0]), np.ones(2)])
def test_evaluate_deployment_rejects_bad_speed(speed):
    aebs, ue, tx, cfg = _ok_inputs()
    with pytest.raises(ValueError):
        evaluate_deployment(aebs, ue, tx, cfg, speed_mps=speed)


@pytest.mark.parametrize("config", [None, {"scenario": "urban"}, "urban"])
def test_evaluate_deployment_requires_an_aebs_config(config):
    aebs, ue, tx, _ = _ok_inputs()
    with pytest.raises(TypeError, match="AeBSConfig"):
        evaluate_deployment(aebs, ue, tx, config)


# ============================================================================================== §3 / §7 magnitudes
def kmeans_hover_metrics(cfg: AeBSConfig, seeds=range(10)):
    """Mean (C Mbit/s, P_tot W, EE Mbit/J) of k-means hover layouts over UE seeds (docs/MODEL.md §3 setup)."""
    caps, powers, ees = [], [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)  # one stream per seed: UEs, then powers, then the k-means restarts
        ue = sample_ues(cfg, rng)
        tx = sample_tx_power(cfg, rng)
        xy = kmeans_layout(ue, cfg, rng)
        m = evaluate_deployment(xy, ue, tx, cfg)
        caps.append(float(m.capacity_bps) * 1e-6)
        powers.append(float(m.total_power_w))
        ees.append(float(m.energy_efficiency) * 1e-6)
    return float(np.mean(caps)), float(np.mean(powers)), float(np.mean(ees))


def test_magnitude_regression_kmeans_hover_m10_urban():
    cap, power, ee = kmeans_hover_metrics(CFG)
    assert cap == pytest.approx(12_100.0, rel=0.05)
    assert power == pytest.approx(3_230.0, rel=0.05)
    assert ee == pytest.approx(3.76, rel=0.05)


def test_magnitude_regression_50_seeds_is_tighter():
    # The 10-seed mean has a ~2% standard error on EE; over 50 seeds the spec values are met to ~0.5%.
    cap, power, ee = kmeans_hover_metrics(CFG, seeds=range(50))
    assert cap == pytest.approx(12_124.0, rel=0.03)
    assert power == pytest.approx(3_228.0, rel=0.01)
    assert ee == pytest.approx(3.76, rel=0.03)


def test_trend_ee_rises_with_number_of_aebs():
    ees = [kmeans_hover_metrics(CFG.replace(n_aebs=m))[2] for m in (8, 10, 12, 14)]
    assert np.all(np.diff(ees) > 0), ees


def test_trend_suburban_above_urban_above_highrise():
    ees = [kmeans_hover_metrics(CFG.replace(scenario=s))[2] for s in ("suburban", "urban", "highrise_urban")]
    assert ees[0] > ees[1] > ees[2], ees
    assert ees[1] > 3.0 * ees[2]  # high-rise is several times below urban (34 dB NLoS excess)


def test_trend_more_beams_higher_ee():
    ees = [kmeans_hover_metrics(CFG.replace(n_beams=n), seeds=range(5))[2] for n in (1, 2, 4, 8)]
    assert np.all(np.diff(ees) > 0), ees


def test_trend_higher_mean_power_lower_hover_ee():
    ees = [kmeans_hover_metrics(CFG.replace(tx_power_mean_w=p), seeds=range(5))[2] for p in (10.0, 20.0, 30.0)]
    assert np.all(np.diff(ees) < 0), ees


def test_kmeans_beats_random_layouts():
    cfg = CFG
    ue = sample_ues(cfg, np.random.default_rng(0))
    tx = sample_tx_power(cfg, np.random.default_rng(1))
    km = float(evaluate_deployment(kmeans_layout(ue, cfg, np.random.default_rng(2)), ue, tx, cfg).energy_efficiency)
    rand = evaluate_deployment(np.random.default_rng(3).uniform(0, 2000, (50, 10, 2)), ue, tx, cfg)
    assert km > 1.4 * float(rand.energy_efficiency.mean())


# ============================================================================================== hypothesis
@st.composite
def valid_configs(draw):
    altitude = draw(st.floats(1.0, 300.0))
    area = draw(st.floats(50.0, 5000.0))
    kwargs = dict(
        scenario=draw(st.sampled_from(sorted(SCENARIOS))),
        n_aebs=draw(st.integers(1, 8)),
        n_ues=draw(st.integers(1, 25)),
        n_beams=draw(st.integers(1, 12)),
        tx_power_mean_w=draw(st.floats(0.5, 100.0)),
        altitude_m=altitude,
        ue_height_m=draw(st.floats(0.0, 0.99)) * altitude,
        area_m=area,
        min_separation_m=draw(st.floats(0.0, 0.05)) * area,
        gain_tx_dbi=draw(st.floats(-20.0, 30.0)),
        gain_rx_dbi=draw(st.floats(-20.0, 30.0)),
        noise_figure_db=draw(st.floats(0.0, 15.0)),
        pc_mode=draw(st.sampled_from(["per_ue", "active_beams", "per_bs"])),
        eta_mode=draw(st.sampled_from(["corrected", "literal"])),
        idle_aebs_transmit=draw(st.booleans()),
    )
    try:
        return AeBSConfig(**kwargs)
    except ValueError:
        assume(False)


@st.composite
def configs_and_layouts(draw):
    cfg = draw(valid_configs())
    m, u, area = cfg.n_aebs, cfg.n_ues, cfg.area_m
    coord = st.one_of(st.floats(0.0, area), st.sampled_from([0.0, area, area / 2]))
    aebs = np.array(draw(st.lists(st.tuples(coord, coord), min_size=m, max_size=m)), dtype=float)
    if m > 1 and draw(st.booleans()):  # coincident AeBSs
        aebs[draw(st.integers(1, m - 1))] = aebs[0]
    ue = np.array(draw(st.lists(st.tuples(coord, coord), min_size=u, max_size=u)), dtype=float)
    for k in range(draw(st.integers(0, min(m, u)))):  # UEs exactly below an AeBS
        ue[k] = aebs[k]
    tx = np.array(draw(st.lists(st.floats(0.0, 200.0), min_size=m, max_size=m)))
    speed = None
    if draw(st.booleans()):
        speed = np.array(draw(st.lists(st.floats(0.0, 200.0), min_size=m, max_size=m)))
    return cfg, aebs, ue, tx, speed


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(configs_and_layouts())
def test_hypothesis_valid_inputs_give_finite_metrics(case):
    cfg, aebs, ue, tx, speed = case
    m = evaluate_deployment(aebs, ue, tx, cfg, speed_mps=speed)
    for name in ("capacity_bps", "comm_power_w", "propulsion_power_w", "total_power_w", "energy_efficiency",
                 "sinr", "ue_rate_bps"):
        value = np.asarray(getattr(m, name))
        assert np.all(np.isfinite(value)), (name, value)
        assert np.all(value >= 0.0), (name, value)
    assert int(m.ues_per_aebs.sum()) == cfg.n_ues
    assert np.all((m.association >= 0) & (m.association < cfg.n_aebs))
    assert float(m.total_power_w) > 0.0


# ============================================================================================== shared pair arrays
def test_pair_arrays_are_the_exact_offsets_and_reuse_their_buffers():
    # from 8,000 entries on the offsets come from a matrix product [-a, 1] @ [1, u]^T (50 layouts here), below from
    # a broadcasting subtraction (5): each entry must be exactly u - a either way
    rng = np.random.default_rng(12)
    for n in (50, 5):
        aebs = rng.uniform(0.0, 2000.0, (n, 7, 2))
        aebs[0, 0] = [0.0, 1e-9]
        for ue in (rng.uniform(0.0, 2000.0, (n, 30, 2)), rng.uniform(0.0, 2000.0, (30, 2))):  # per layout, shared
            pairs = pair_arrays(aebs, ue)
            ue_b = np.broadcast_to(ue, (n, 30, 2))
            dx = ue_b[:, None, :, 0] - aebs[:, :, None, 0]
            dy = ue_b[:, None, :, 1] - aebs[:, :, None, 1]
            np.testing.assert_array_equal(pairs.dx_m, dx)
            np.testing.assert_array_equal(pairs.dy_m, dy)
            np.testing.assert_array_equal(pairs.dx2_m2, dx * dx)
            np.testing.assert_array_equal(pairs.r2_m2, dx * dx + dy * dy)
        single = pair_arrays(aebs[2], ue)
        np.testing.assert_array_equal(single.r2_m2, pairs.r2_m2[2])
    moved = aebs + 1.5
    again = pair_arrays(moved, ue, reuse=pairs)
    assert again.r2_m2 is pairs.r2_m2 and again.work[0] is pairs.work[0]  # no new (..., M, U) arrays
    np.testing.assert_array_equal(again.dx_m, ue[None, None, :, 0] - moved[:, :, None, 0])
    assert pair_arrays(moved[:3], ue, reuse=pairs).r2_m2.shape == (3, 7, 30)  # another shape: new arrays


@pytest.mark.parametrize("n_aebs", [1, 4, 300])  # 300: the uint16 weights
def test_first_argmax_is_argmax_with_ties_to_the_lowest_index(n_aebs):
    rng = np.random.default_rng(n_aebs)
    for n in (1, 60):  # below and above the size from which it does without argmax
        values = rng.integers(0, 4, size=(n, n_aebs, 50)).astype(np.float64)  # many ties
        np.testing.assert_array_equal(_first_argmax(values, values.max(axis=-2)), values.argmax(axis=-2))
        assert _first_argmax(values, values.max(axis=-2)).dtype == np.intp
