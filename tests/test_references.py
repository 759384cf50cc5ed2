"""Tests of env/references/: the random, k-means and optimized reference layouts (docs/MODEL.md §3, §5, §8)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from env.config import AeBSConfig
from env.physics import evaluate_deployment, propulsion_power
from env.references import (
    EnergyAwareController,
    OptimizationResult,
    assign_sites,
    kmeans_layout,
    kmeans_snapped_layout,
    max_speed_mps,
    mean_random_ee,
    min_energy_speed_mps,
    optimize_layout,
    optimized_layout,
    propulsion_energy_per_m,
    random_layout,
    random_layouts,
    sample_tx_power,
    sample_ues,
)
from env.references.optimizer import _MoveEvaluator

DEFAULT = AeBSConfig()
#: A small setting for the optimizer tests: 4 AeBSs, 30 UEs on a 1 km square.
SMALL = AeBSConfig(n_aebs=4, n_ues=30, area_m=1000.0)


def _scenario(config: AeBSConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """UEs as the env draws them (default_rng(seed)), transmit powers from a separate stream."""
    ue = sample_ues(config, np.random.default_rng(seed))
    tx = sample_tx_power(config, np.random.default_rng([seed, 1]))
    return ue, tx


def _hover_ee(layout: np.ndarray, ue: np.ndarray, tx: np.ndarray, config: AeBSConfig) -> float:
    return float(evaluate_deployment(layout, ue, tx, config).energy_efficiency)


def _assert_feasible(layout: np.ndarray, config: AeBSConfig) -> None:
    assert layout.shape == (config.n_aebs, 2)
    assert np.all(np.isfinite(layout))
    assert np.all(layout >= 0.0) and np.all(layout <= config.area_m)
    dist = np.linalg.norm(layout[:, None] - layout[None], axis=-1)
    dist[np.diag_indices(config.n_aebs)] = np.inf
    assert dist.min() >= config.min_separation_m


# ---------------------------------------------------------------------------------------------- sampling
def test_sample_ues_and_tx_power_follow_the_env_rules() -> None:
    ue = sample_ues(DEFAULT, np.random.default_rng(3))
    assert ue.shape == (DEFAULT.n_ues, 2)
    assert np.all((ue >= 0) & (ue <= DEFAULT.area_m))
    np.testing.assert_array_equal(ue, np.random.default_rng(3).uniform(0, DEFAULT.area_m, (DEFAULT.n_ues, 2)))
    tx = sample_tx_power(DEFAULT, np.random.default_rng(3))
    assert tx.shape == (DEFAULT.n_aebs,)
    assert np.all(tx >= DEFAULT.tx_power_min_w)
    # a wide distribution exercises the truncation at tx_power_min_w
    wide = DEFAULT.replace(n_aebs=200, tx_power_mean_w=1.0, tx_power_std_w=5.0, min_separation_m=1.0)
    tx = sample_tx_power(wide, 0)
    assert np.any(tx == wide.tx_power_min_w) and np.all(tx >= wide.tx_power_min_w)


# ---------------------------------------------------------------------------------------------- random
@pytest.mark.parametrize("config", [DEFAULT, DEFAULT.replace(min_separation_m=300.0), SMALL])
def test_random_layout_respects_bounds_and_min_separation(config: AeBSConfig) -> None:
    for seed in range(20):
        _assert_feasible(random_layout(config, np.random.default_rng(seed)), config)
    batch = random_layouts(config, 0, 200)
    assert batch.shape == (200, config.n_aebs, 2)
    for layout in batch:
        _assert_feasible(layout, config)


def test_random_layout_differs_across_seeds_and_repeats_per_seed() -> None:
    a = random_layout(DEFAULT, np.random.default_rng(0))
    b = random_layout(DEFAULT, np.random.default_rng(1))
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(a, random_layout(DEFAULT, 0))


def test_random_layouts_rejection_is_unbiased_enough() -> None:
    # the rejection redraws points, it must not pile them up anywhere: the mean stays at the centre
    batch = random_layouts(DEFAULT.replace(min_separation_m=300.0), 0, 400)
    assert np.allclose(batch.mean(axis=(0, 1)), DEFAULT.area_m / 2, rtol=0.05)


def test_mean_random_ee_matches_the_spec_magnitude() -> None:
    # docs/MODEL.md §3/§5: random hover EE ~2.05 Mbit/J (urban, M = 10, 100 UEs)
    # (an rng stream independent of the UEs': the same seed would put the first layouts right on the UEs)
    values = [mean_random_ee(*_scenario(DEFAULT, s), DEFAULT, [s, 2], n_layouts=300) for s in range(3)]
    assert 1.8e6 < np.mean(values) < 2.4e6


# ---------------------------------------------------------------------------------------------- k-means
def test_kmeans_layout_beats_random_on_the_default_config() -> None:
    km_ee, rand_ee = [], []
    for seed in range(3):
        ue, tx = _scenario(DEFAULT, seed)
        layout = kmeans_layout(ue, DEFAULT, np.random.default_rng(seed))
        _assert_feasible(layout, DEFAULT)
        km_ee.append(_hover_ee(layout, ue, tx, DEFAULT))
        rand_ee.append(mean_random_ee(ue, tx, DEFAULT, [seed, 2], n_layouts=200))
        assert km_ee[-1] > 1.4 * rand_ee[-1]
    # docs/MODEL.md §3: k-means ~3.76 Mbit/J averaged over UE seeds (3.85 in the §5 table)
    assert 3.3e6 < np.mean(km_ee) < 4.3e6


def test_kmeans_squared_distances_are_bitwise_the_summed_squares() -> None:
    """The restarts' distances are summed by hand for speed; they must be exactly what the reduction gave, so that
    every k-means (and every reference built on it) is unchanged."""
    from env.references.kmeans import _sq_dist

    rng = np.random.default_rng(0)
    points, centers = rng.uniform(0.0, 2000.0, (100, 2)), rng.uniform(0.0, 2000.0, (7, 10, 2))
    expected = np.sum((points[None, :, None, :] - centers[:, None, :, :]) ** 2, axis=-1)
    assert np.array_equal(_sq_dist(points, centers), expected)


def test_kmeans_layout_is_near_the_cluster_centroids() -> None:
    # three tight blobs and three AeBSs: the layout must find the blob centres
    config = AeBSConfig(n_aebs=3, n_ues=90)
    rng = np.random.default_rng(0)
    centres = np.array([[300.0, 300.0], [1500.0, 400.0], [900.0, 1700.0]])
    ue = np.repeat(centres, 30, axis=0) + rng.normal(scale=20.0, size=(90, 2))
    layout = kmeans_layout(ue, config, rng)
    dist = np.linalg.norm(layout[:, None] - centres[None], axis=-1)
    assert np.all(dist.min(axis=0) < 15.0)


@pytest.mark.parametrize("n_ues", [1, 5, 10])
def test_kmeans_layout_handles_few_or_coincident_ues(n_ues: int) -> None:
    config = DEFAULT.replace(n_ues=n_ues)
    ue = np.full((n_ues, 2), 1000.0)  # all UEs at one point: every centroid coincides, so nudging is needed
    _assert_feasible(kmeans_layout(ue, config, 0), config)
    corner = np.zeros((n_ues, 2))  # ... and at a corner, where clipping fights the nudge
    _assert_feasible(kmeans_layout(corner, config, 0), config)


@pytest.mark.parametrize("objective", ["ee", "ee_qos"])
def test_snapped_layout_chosen_by_objective_is_at_least_the_inertias(objective: str) -> None:
    """select="objective" chooses among the same restarts as select="inertia" (one generator seed), so its snapped
    layout's objective at the powers given is never below the inertia choice's; on some seed it is above, and every
    AeBS sits on a UE."""
    from env import qos

    config = DEFAULT.replace(objective=objective)
    gains = []
    for seed in range(4):
        ue, tx = _scenario(config, seed)
        best = kmeans_snapped_layout(ue, config, np.random.default_rng(seed), select="objective", tx_power_w=tx)
        plain = kmeans_snapped_layout(ue, config, np.random.default_rng(seed))
        _assert_feasible(best, config)
        assert np.min(np.linalg.norm(best[:, None] - ue[None], axis=-1), axis=1).max() < 1e-9
        value = [float(qos.objective_value(m.energy_efficiency, m.rate_shortfall, config))
                 for m in (evaluate_deployment(xy, ue, tx, config) for xy in (best, plain))]
        assert value[0] >= value[1]
        gains.append(value[0] - value[1])
    assert max(gains) > 0.0


def test_snapped_layout_selection_has_nothing_to_choose_with_few_ues() -> None:
    config = DEFAULT.replace(n_ues=6)
    ue, tx = _scenario(config, 0)
    np.testing.assert_array_equal(kmeans_snapped_layout(ue, config, 3, select="objective", tx_power_w=tx),
                                  kmeans_snapped_layout(ue, config, 3))


def test_snapped_layout_selection_is_validated() -> None:
    ue, tx = _scenario(DEFAULT, 0)
    with pytest.raises(ValueError, match=r"select must be one of \('inertia', 'objective'\), got 'ee'"):
        kmeans_snapped_layout(ue, DEFAULT, 0, select="ee")
    with pytest.raises(ValueError, match="tx_power_w applies to select='objective' only"):
        kmeans_snapped_layout(ue, DEFAULT, 0, tx_power_w=tx)
    with pytest.raises(ValueError, match=r"tx_power_w must have shape \(10,\)"):
        kmeans_snapped_layout(ue, DEFAULT, 0, select="objective", tx_power_w=tx[:3])
    with pytest.raises(ValueError, match="n_init must be an int >= 1"):
        kmeans_snapped_layout(ue, DEFAULT, 0, select="objective", n_init=0)


# ---------------------------------------------------------------------------------------------- fast evaluator
VARIANTS = [
    DEFAULT,
    DEFAULT.replace(scenario="highrise_urban", pc_mode="active_beams"),
    DEFAULT.replace(eta_mode="literal", scenario="suburban"),
    DEFAULT.replace(idle_aebs_transmit=False, n_beams=2),
    DEFAULT.replace(pc_mode="per_bs", n_aebs=1),
    DEFAULT.replace(n_aebs=3, n_ues=7, gain_tx_dbi=10.0, noise_figure_db=7.0),
]


@pytest.mark.parametrize("config", VARIANTS, ids=lambda c: f"{c.scenario}-{c.pc_mode}-{c.eta_mode}-idle{int(c.idle_aebs_transmit)}-M{c.n_aebs}")
def test_fast_evaluator_agrees_with_evaluate_deployment(config: AeBSConfig) -> None:
    rng = np.random.default_rng(5)
    ue, tx = _scenario(config, 5)
    base = kmeans_layout(ue, config, rng)  # a layout where most AeBSs serve someone (and some UEs sit close)
    ev = _MoveEvaluator(ue, tx, config, base)
    np.testing.assert_allclose(ev.score, _hover_ee(base, ue, tx, config), rtol=1e-9)

    n_cand = 256
    ks = rng.integers(0, config.n_aebs, n_cand)
    xy = rng.uniform(0.0, config.area_m, (n_cand, 2))
    xy[:64] = ue[rng.integers(0, len(ue), 64)]  # right above a UE: the regime of the optimum
    xy[64:96] = base[rng.integers(0, config.n_aebs, 32)] + rng.normal(scale=5.0, size=(32, 2))  # near another AeBS
    layouts = np.repeat(base[None], n_cand, axis=0)
    layouts[np.arange(n_cand), ks] = xy
    ref = evaluate_deployment(layouts, ue, tx, config)

    capacity, power, _shortfall = ev.metrics(ks, ev.rows(ks, xy))  # mixed AeBSs (pattern-search batch)
    np.testing.assert_allclose(capacity, ref.capacity_bps, rtol=1e-9)
    np.testing.assert_allclose(power, ref.total_power_w, rtol=1e-9)
    np.testing.assert_allclose(ev.evaluate(ks, ev.rows(ks, xy)), ref.energy_efficiency, rtol=1e-9)

    k = config.n_aebs - 1  # one AeBS (site-swap batch)
    layouts = np.repeat(base[None], n_cand, axis=0)
    layouts[:, k] = xy
    ref = evaluate_deployment(layouts, ue, tx, config)
    ee = ev.evaluate_one(k, ev.rows(np.full(n_cand, k), xy))
    np.testing.assert_allclose(ee, ref.energy_efficiency, rtol=1e-9)

    # after a move the base statistics are rebuilt: the evaluator keeps agreeing
    ev.move(k, xy[0], ev.rows(np.array([k]), xy[:1])[0])
    np.testing.assert_allclose(ev.score, ref.energy_efficiency[0], rtol=1e-9)
    np.testing.assert_allclose(ev.evaluate(ks, ev.rows(ks, xy)), evaluate_deployment(
        np.where((np.arange(config.n_aebs) == ks[:, None])[..., None], xy[:, None], ev.aebs_xy[None]), ue, tx, config
    ).energy_efficiency, rtol=1e-9)


# ---------------------------------------------------------------------------------------------- optimizer
def test_optimized_layout_with_small_budget_beats_kmeans() -> None:
    for seed in range(2):
        ue, tx = _scenario(SMALL, seed)
        km = _hover_ee(kmeans_layout(ue, SMALL, np.random.default_rng(seed)), ue, tx, SMALL)
        res = optimize_layout(ue, tx, SMALL, np.random.default_rng(seed), n_starts=4, time_limit_s=None)
        assert isinstance(res, OptimizationResult)
        _assert_feasible(res.layout, SMALL)
        assert res.energy_efficiency > 1.05 * km
        np.testing.assert_allclose(res.energy_efficiency, _hover_ee(res.layout, ue, tx, SMALL), rtol=1e-12)
        # the bookkeeping is consistent
        assert res.n_starts == 4 and not res.timed_out
        assert res.start_kinds == ("kmeans", "random", "ue_subset", "random")
        assert len(res.start_ee) == len(res.start_initial_ee) == len(res.history) == 4
        assert all(after >= before for before, after in zip(res.start_initial_ee, res.start_ee))
        np.testing.assert_allclose(max(res.start_ee), res.energy_efficiency, rtol=1e-9)
        best_so_far = [h[2] for h in res.history]
        assert best_so_far == sorted(best_so_far)
        assert res.n_evaluations > 4 * SMALL.n_aebs and res.wall_time_s > 0


def test_optimizer_kicks_and_is_reproducible() -> None:
    ue, tx = _scenario(SMALL, 3)
    res = optimize_layout(ue, tx, SMALL, 3, n_starts=12, time_limit_s=None)
    assert res.start_kinds[8:] == ("kick",) * 4
    _assert_feasible(res.layout, SMALL)
    np.testing.assert_array_equal(optimized_layout(ue, tx, SMALL, 3, n_starts=12, time_limit_s=None), res.layout)


def test_optimizer_respects_a_large_min_separation() -> None:
    # UEs in one tight cluster pull every AeBS together; d_min must still hold
    config = SMALL.replace(min_separation_m=80.0)
    rng = np.random.default_rng(0)
    ue = 500.0 + rng.normal(scale=30.0, size=(config.n_ues, 2))
    tx = sample_tx_power(config, rng)
    res = optimize_layout(ue, tx, config, rng, n_starts=3, time_limit_s=None)
    _assert_feasible(res.layout, config)


def test_optimizer_time_limit_stops_early_with_a_feasible_layout() -> None:
    ue, tx = _scenario(DEFAULT, 0)
    res = optimize_layout(ue, tx, DEFAULT, 0, n_starts=1000, time_limit_s=0.05)
    assert res.timed_out and res.n_starts < 1000
    _assert_feasible(res.layout, DEFAULT)
    assert res.wall_time_s < 5.0


@pytest.mark.parametrize("n_starts", [0, -3, 2.5, True, "8", None])
def test_bad_n_starts_raises(n_starts: object) -> None:
    ue, tx = _scenario(SMALL, 0)
    with pytest.raises(ValueError, match="n_starts"):
        optimize_layout(ue, tx, SMALL, 0, n_starts=n_starts)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_starts"):
        optimized_layout(ue, tx, SMALL, 0, n_starts=n_starts)  # type: ignore[arg-type]


@pytest.mark.parametrize("limit", [0, -1.0, float("nan"), float("inf"), "10"])
def test_bad_time_limit_raises(limit: object) -> None:
    ue, tx = _scenario(SMALL, 0)
    with pytest.raises(ValueError, match="time_limit_s"):
        optimize_layout(ue, tx, SMALL, 0, n_starts=1, time_limit_s=limit)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- validation
def test_bad_inputs_raise_value_error_naming_the_parameter() -> None:
    ue, tx = _scenario(SMALL, 0)
    bad_ue = [ue[:, :1], ue[None], np.empty((0, 2)), np.where(np.arange(ue.size).reshape(ue.shape) == 3, np.nan, ue)]
    for value in bad_ue:
        with pytest.raises(ValueError, match="ue_xy"):
            kmeans_layout(value, SMALL, 0)
        with pytest.raises(ValueError, match="ue_xy"):
            optimize_layout(value, tx, SMALL, 0, n_starts=1)
        with pytest.raises(ValueError, match="ue_xy"):
            mean_random_ee(value, tx, SMALL, 0)
    for value in [tx[:-1], tx[None], np.append(tx[:-1], np.inf), -tx]:
        with pytest.raises(ValueError, match="tx_power_w"):
            optimize_layout(ue, value, SMALL, 0, n_starts=1)
        with pytest.raises(ValueError, match="tx_power_w"):
            mean_random_ee(ue, value, SMALL, 0)
    with pytest.raises(ValueError, match="n_layouts"):
        mean_random_ee(ue, tx, SMALL, 0, n_layouts=0)
    with pytest.raises(ValueError, match=r"^n must"):
        random_layouts(SMALL, 0, 0)
    with pytest.raises(ValueError, match="n_init"):
        kmeans_layout(ue, SMALL, 0, n_init=0)
    with pytest.raises(TypeError, match="config"):
        random_layout({"n_aebs": 3}, 0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="rng"):
        random_layout(SMALL, "seed")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- §5 requirement
@pytest.mark.slow
def test_default_budget_reaches_the_spec_ratio_over_random() -> None:
    """docs/MODEL.md §5 urban: optimizer ~3.90x the mean of 500 random layouts; require >= 3.8x on average, <= 60 s each."""
    ratios = []
    for seed in range(3):
        ue, tx = _scenario(DEFAULT, seed)
        res = optimize_layout(ue, tx, DEFAULT, np.random.default_rng([seed, 4]))
        _assert_feasible(res.layout, DEFAULT)
        assert res.cpu_time_s <= 60.0 and not res.timed_out
        ratios.append(res.energy_efficiency / mean_random_ee(ue, tx, DEFAULT, [seed, 2], n_layouts=500))
    assert np.mean(ratios) >= 3.8, ratios


# ---------------------------------------------------------------------------------------------- energy-aware heuristic
@pytest.mark.parametrize(
    "config",
    [DEFAULT, DEFAULT.replace(dt_s=2.0), DEFAULT.replace(mean_induced_speed_mps=8.0, fuselage_drag_ratio=1.2)],
    ids=["default", "dt2", "other-rotor"],
)
def test_min_energy_speed_is_the_argmin_of_energy_per_metre(config: AeBSConfig) -> None:
    v_max = max_speed_mps(config)
    assert v_max == config.max_step_m / config.dt_s
    grid = np.linspace(1e-3, v_max, 1_000_001)  # spacing 1e-4 v_max
    energy = propulsion_power(grid, config) / grid
    v_star = min_energy_speed_mps(config)
    assert 0.0 < v_star < v_max
    assert abs(v_star - grid[np.argmin(energy)]) <= 2 * (grid[1] - grid[0])
    # the refined minimum is at least as low as the best grid point (to rounding)
    assert float(propulsion_energy_per_m(v_star, config)) <= energy.min() * (1 + 1e-12)
    np.testing.assert_allclose(propulsion_energy_per_m(grid[:5], config), energy[:5], rtol=0.0)


def test_min_energy_speed_of_the_default_config_and_the_speed_cap() -> None:
    # Measured with the dense-grid check above: P(V)/V is least at ~18.05 m/s (10.33 J/m; hover is 122.8 W).
    assert min_energy_speed_mps(DEFAULT) == pytest.approx(18.046, abs=1e-3)
    # A cap below the unconstrained minimum: P(V)/V still falls at the cap, so the cap is the answer.
    slow = DEFAULT.replace(max_step_m=10.0)
    assert min_energy_speed_mps(slow) == max_speed_mps(slow) == 10.0


@pytest.mark.parametrize("seed", range(5))
def test_assign_sites_is_the_minimum_total_distance_assignment(seed: int) -> None:
    rng = np.random.default_rng(seed)
    start, sites = rng.uniform(0.0, 2000.0, (2, 4, 2))
    dist = np.linalg.norm(start[:, None] - sites[None], axis=-1)
    brute = min(itertools.permutations(range(4)), key=lambda p: dist[np.arange(4), list(p)].sum())
    got = assign_sites(start, sites)
    assert sorted(got.tolist()) == [0, 1, 2, 3]
    assert got.tolist() == list(brute)  # continuous random points: the optimum is unique
    assert dist[np.arange(4), got].sum() == pytest.approx(dist[np.arange(4), list(brute)].sum(), rel=1e-12)


def test_controller_flies_straight_at_the_min_energy_speed_then_hovers() -> None:
    config = AeBSConfig(n_aebs=4, n_ues=10)
    rng = np.random.default_rng(7)
    start = rng.uniform(0.0, 2000.0, (4, 2))
    sites = rng.uniform(0.0, 2000.0, (4, 2))
    sites[0] = start[2] + [5.0, 0.0]  # one AeBS arrives within the first step: that step is capped at 5 m
    ctrl = EnergyAwareController(sites, config)
    targets = ctrl.reset(start)
    np.testing.assert_array_equal(targets, sites[assign_sites(start, sites)])
    v_step_m = min_energy_speed_mps(config) * config.dt_s
    pos = start.copy()
    arrived_at = np.full(4, -1)
    for t in range(200):
        left_m = np.linalg.norm(targets - pos, axis=1)
        action = ctrl.actions(pos)
        assert np.all(np.abs(action) <= 1.0)
        move = action * config.max_step_m  # what the env makes of the action (no clip, no collision here)
        np.testing.assert_allclose(move, ctrl.displacement_m(pos), rtol=1e-12, atol=1e-12)
        step_m = np.linalg.norm(move, axis=1)
        np.testing.assert_allclose(step_m, np.minimum(v_step_m, left_m), rtol=1e-9, atol=1e-9)
        flying = left_m > 1e-6
        # straight line: every move points at the target
        cos = np.einsum("ij,ij->i", move[flying], (targets - pos)[flying]) / (step_m[flying] * left_m[flying])
        np.testing.assert_allclose(cos, 1.0, atol=1e-12)
        pos = pos + move
        newly = (np.linalg.norm(targets - pos, axis=1) <= 1e-6) & (arrived_at < 0)
        arrived_at[newly] = t
        if np.all(arrived_at >= 0) and t > arrived_at.max() + 3:
            break
    np.testing.assert_allclose(pos, targets, atol=1e-6)
    expected_steps = np.ceil(np.linalg.norm(targets - start, axis=1) / v_step_m - 1e-9) - 1
    np.testing.assert_array_equal(arrived_at, expected_steps)
    np.testing.assert_array_equal(ctrl.actions(pos), 0.0)  # hovering
    # an explicit speed is used as given
    fast = EnergyAwareController(sites, config, speed_mps=100.0)
    fast.reset(start)
    np.testing.assert_allclose(np.linalg.norm(fast.displacement_m(start), axis=1),
                               np.minimum(100.0, np.linalg.norm(targets - start, axis=1)), rtol=1e-12)


def test_heuristic_bad_inputs_raise_naming_the_parameter() -> None:
    config = AeBSConfig(n_aebs=3, n_ues=10)
    sites = np.array([[100.0, 100.0], [500.0, 500.0], [900.0, 100.0]])
    for bad in (sites[:2], sites[:, :1], np.where(sites == 500.0, np.nan, sites)):
        with pytest.raises(ValueError, match="sites_xy"):
            EnergyAwareController(bad, config)
        with pytest.raises(ValueError, match="sites_xy"):
            assign_sites(sites, bad)
    for speed in (0.0, -1.0, 100.5, float("nan"), float("inf"), "18", True):
        with pytest.raises(ValueError, match="speed_mps"):
            EnergyAwareController(sites, config, speed_mps=speed)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="config"):
        EnergyAwareController(sites, {"n_aebs": 3})  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="config"):
        min_energy_speed_mps(None)  # type: ignore[arg-type]
    ctrl = EnergyAwareController(sites, config)
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.actions(sites)
    with pytest.raises(ValueError, match="aebs_xy"):
        ctrl.reset(sites[:2])
    ctrl.reset(sites)
    with pytest.raises(ValueError, match="aebs_xy"):
        ctrl.actions(np.zeros((3, 3)))
    for speed in (0.0, -2.0, np.nan):
        with pytest.raises(ValueError, match="speed_mps"):
            propulsion_energy_per_m(speed, config)


# ============================================================================================== issue 12: determinism
def _loaded_clock(monkeypatch, step_s: float) -> None:
    """A machine under load: every clock reading of the optimizer is ``step_s`` later than the previous one."""
    import env.references.optimizer as references

    ticks = itertools.count()
    monkeypatch.setattr(references.time, "perf_counter", lambda: next(ticks) * step_s)


def _small_scenario():
    cfg = AeBSConfig(n_aebs=4, n_ues=30)
    rng = np.random.default_rng(7)
    return rng.uniform(0, cfg.area_m, (cfg.n_ues, 2)), np.full(cfg.n_aebs, cfg.tx_power_mean_w), cfg


@pytest.mark.parametrize("budget_name", ["quick", "paper"])
def test_optimized_reference_of_the_budgets_does_not_depend_on_machine_load(monkeypatch, budget_name):
    from experiments.budgets import BUDGETS

    ue, tx, cfg = _small_scenario()
    settings = BUDGETS[budget_name].references
    budget = min(settings.optimizer_starts, 2)  # the paper's 8 starts behave alike; 2 keep the test short
    quiet = optimize_layout(ue, tx, cfg, np.random.default_rng(0), n_starts=budget,
                            time_limit_s=settings.optimizer_time_limit_s)
    _loaded_clock(monkeypatch, 1.0)  # a stalled machine: every batched move takes a second
    loaded = optimize_layout(ue, tx, cfg, np.random.default_rng(0), n_starts=budget,
                             time_limit_s=settings.optimizer_time_limit_s)
    assert not quiet.timed_out and not loaded.timed_out
    assert loaded.energy_efficiency == quiet.energy_efficiency
    np.testing.assert_array_equal(loaded.layout, quiet.layout)


def test_evaluation_budget_is_deterministic_and_the_safety_net_is_reported(monkeypatch):
    from experiments.reference_jobs import optimizer_safety_net_note

    ue, tx, cfg = _small_scenario()
    runs = [optimize_layout(ue, tx, cfg, np.random.default_rng(3), n_starts=50, max_evaluations=400) for _ in range(2)]
    assert all(r.evaluations_capped and not r.timed_out for r in runs)
    assert runs[0].energy_efficiency == runs[1].energy_efficiency and runs[0].n_evaluations == runs[1].n_evaluations
    assert 400 <= runs[0].n_evaluations < 400 + 2000  # stops within one batched move of the cap
    with pytest.raises(ValueError, match="max_evaluations"):
        optimize_layout(ue, tx, cfg, 0, max_evaluations=0)

    _loaded_clock(monkeypatch, 100.0)  # the safety net binds: reported, not hidden
    stopped = optimize_layout(ue, tx, cfg, np.random.default_rng(3), n_starts=50, time_limit_s=150.0)
    assert stopped.timed_out and not stopped.evaluations_capped
    assert optimizer_safety_net_note([{"optimizer_timed_out": [False, True]}]).startswith("warning")
    assert optimizer_safety_net_note([{"optimizer_timed_out": [False, False]}]) is None
