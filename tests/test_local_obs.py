"""The "local" observation mode: every feature against a direct computation on hand-placed layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from env.physics import evaluate_deployment
from sb3_hcmix.layout import JointLayout

# 2 AeBSs, rings of outer radii 100 * (k / 2)^2 = 25 and 100 m, 4 sectors of 90 degrees
LOCAL = AeBSConfig(n_aebs=2, n_ues=8, obs_mode="local", sensing_range_m=100.0, sensing_sectors=4, sensing_rings=2,
                   obs_range_m=300.0, area_m=2000.0)


def observe(config: AeBSConfig, aebs_xy, ue_xy) -> np.ndarray:
    """(M, obs_dim) observations of hand-placed AeBSs and UEs (metrics re-evaluated for the new layout)."""
    env = MultiAeBSParallelEnv(config)
    env.reset(seed=0)
    sim = env.sim
    sim.ue_xy = np.asarray(ue_xy, dtype=np.float64)
    sim.aebs_xy = np.asarray(aebs_xy, dtype=np.float64)
    from env.sampling import pairwise_distance_m

    sim._dist_m = pairwise_distance_m(sim.aebs_xy)
    sim.metrics = evaluate_deployment(sim.aebs_xy, sim.ue_xy, sim.tx_power_w, config)
    return sim.observations().astype(np.float64)


def split(config: AeBSConfig, obs_row: np.ndarray) -> dict[str, np.ndarray]:
    cells = config.sensing_sectors * config.sensing_rings
    return {
        "pos": obs_row[:2],
        "counts": obs_row[2 : 2 + cells].reshape(config.sensing_rings, config.sensing_sectors),
        "load": obs_row[2 + cells],
        "rate_share": obs_row[3 + cells],
        "neighbours": obs_row[4 + cells :].reshape(config.n_aebs - 1, 3),
    }


def test_dimensions_and_ring_edges():
    assert LOCAL.sensing_ring_edges_m == (25.0, 100.0)
    assert LOCAL.agent_obs_dim == 2 + 8 + 2 + 3
    assert LOCAL.state_dim == 4 * 2 + 100  # the UE histogram is part of the state in the local mode
    paper = LOCAL.replace(obs_mode="paper")
    assert paper.agent_obs_dim == 4 and paper.state_dim == 8


def test_sector_and_ring_boundaries_and_inclusive_sensing_radius():
    a = np.array([1000.0, 1000.0])
    # one equal share of UEs is 8 / 2 = 4, so one UE counts 0.25
    ues = a + np.array(
        [
            [0.0, 0.0],  # right under the AeBS: sector 0, ring 0
            [25.0, 0.0],  # exactly on the inner ring edge: ring 0 (rings are (r_{k-1}, r_k])
            [0.0, 26.0],  # 90 deg exactly: sector 1, ring 1
            [-50.0, 0.0],  # 180 deg: sector 2, ring 1
            [0.0, -100.0],  # 270 deg, exactly at the sensing radius (inclusive): sector 3, ring 1
            [0.0, -100.001],  # just beyond the sensing radius: not counted
            [10.0, -1e-9],  # just below the +x axis: sector 3, ring 0
            [1500.0, 0.0],  # far away
        ]
    )
    obs = observe(LOCAL, [a, [300.0, 300.0]], ues)
    counts = split(LOCAL, obs[0])["counts"] * 4.0
    expected = np.zeros((2, 4))
    expected[0, 0] = 2  # under the AeBS and on the inner edge
    expected[0, 3] = 1
    expected[1, 1] = expected[1, 2] = expected[1, 3] = 1
    np.testing.assert_allclose(counts, expected, atol=1e-12)


# the defaults, the bounds; sector counts read off signs (1, 2, 4, 8) and by arctan2 (6, 64)
@pytest.mark.parametrize("cells", [{}, {"sensing_sectors": 64, "sensing_rings": 16}, {"sensing_sectors": 6},
                                   {"sensing_sectors": 2, "sensing_rings": 1}, {"sensing_sectors": 1}])
def test_empty_rings_are_zero_and_counts_match_a_direct_computation(cells):
    rng = np.random.default_rng(3)
    config = AeBSConfig(n_aebs=4, n_ues=60, obs_mode="local", sensing_range_m=500.0, **cells)
    aebs = np.array([[400.0, 400.0], [1600.0, 400.0], [1000.0, 1500.0], [40.0, 1900.0]])
    ues = rng.uniform(0, 2000, size=(60, 2))
    obs = observe(config, aebs, ues)
    edges = np.array(config.sensing_ring_edges_m)
    for i in range(4):
        direct = np.zeros((config.sensing_rings, config.sensing_sectors))
        for u in ues:
            d = u - aebs[i]
            r = math.hypot(*d)
            if r > config.sensing_range_m:
                continue
            ring = int(np.argmax(r <= edges))
            sector = int((math.atan2(d[1], d[0]) % (2 * math.pi)) // (2 * math.pi / config.sensing_sectors))
            direct[ring, sector] += 1
        got = split(config, obs[i])["counts"] * (60 / 4)
        np.testing.assert_allclose(got, direct, atol=1e-9)
    # nobody near the corner AeBS's empty side: its counts sum to the UEs within range
    within = (np.hypot(*(ues - aebs[3]).T) <= 500.0).sum()
    assert split(config, obs[3])["counts"].sum() * 15 == pytest.approx(within)


@pytest.mark.parametrize("n_sectors", [1, 2, 4, 8])
def test_sectors_on_the_axes_and_diagonals_start_their_sector(n_sectors):
    # S in (1, 2, 4, 8) is read off the signs and |dy| >= |dx|: exact on every boundary, [k 2pi/S, (k+1) 2pi/S)
    config = AeBSConfig(n_aebs=2, n_ues=9, obs_mode="local", sensing_range_m=100.0, sensing_sectors=n_sectors,
                        sensing_rings=1, obs_range_m=300.0)
    a = np.array([1000.0, 1000.0])
    # at 0, 45, ..., 315 degrees, and right under the AeBS (sector 0)
    unit = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    ues = np.concatenate([a + 30.0 * np.array(unit, dtype=float), a[None]])
    counts = split(config, observe(config, [a, [300.0, 300.0]], ues)[0])["counts"][0] * (9 / 2)
    expected = np.bincount([k * n_sectors // 8 for k in range(8)] + [0], minlength=n_sectors)
    np.testing.assert_allclose(counts, expected, atol=1e-9)


def test_a_partial_reset_of_the_batched_simulator_recomputes_its_observations():
    # the (AeBS, UE) arrays of the last step serve the next observation only while the positions are still theirs
    from env.simulator import AeBSSimulator, BatchedAeBSSimulator

    config = AeBSConfig(n_aebs=4, n_ues=30, obs_mode="local", resample_ues=True, sensing_range_m=600.0)
    batched, singles = BatchedAeBSSimulator(config, 3), [AeBSSimulator(config) for _ in range(3)]
    rngs = [np.random.default_rng(s) for s in range(3)]
    twins = [np.random.default_rng(s) for s in range(3)]
    batched.reset(np.arange(3), rngs)
    for sim, rng in zip(singles, twins, strict=True):
        sim.reset(rng)
    actions = np.random.default_rng(9).uniform(-1.0, 1.0, size=(6, 3, 4, 2))
    for t in range(6):
        if t == 3:  # copy 1 alone starts a new episode (new positions and UEs, in place)
            batched.reset(np.array([1]), [rngs[1]])
            singles[1].reset(twins[1])
        else:
            batched.step(actions[t])
            for c, sim in enumerate(singles):
                sim.step(actions[t, c])
        np.testing.assert_array_equal(batched.joint_observation(), np.stack([s.joint_observation() for s in singles]))


def test_load_and_rate_share_are_the_aebs_own():
    rng = np.random.default_rng(5)
    config = AeBSConfig(n_aebs=3, n_ues=30, obs_mode="local")
    aebs = np.array([[500.0, 500.0], [1500.0, 500.0], [1000.0, 1500.0]])
    ues = rng.uniform(0, 2000, size=(30, 2))
    obs = observe(config, aebs, ues)
    env = MultiAeBSParallelEnv(config)
    env.reset(seed=0)
    metrics = evaluate_deployment(aebs, ues, env.tx_power_w, config)
    for i in range(3):
        parts = split(config, obs[i])
        assert parts["load"] == pytest.approx(metrics.ues_per_aebs[i] / (30 / 3), rel=1e-6)
        rate = metrics.ue_rate_bps[metrics.association == i].sum()
        assert parts["rate_share"] == pytest.approx(3 * rate / metrics.capacity_bps, rel=1e-5)
        np.testing.assert_allclose(parts["pos"], aebs[i] / 2000.0, rtol=1e-6)


def test_neighbours_are_relative_offsets_nearest_first_within_range():
    config = AeBSConfig(n_aebs=4, n_ues=10, obs_mode="local", obs_range_m=200.0)
    aebs = np.array([[1000.0, 1000.0], [1000.0, 1150.0], [1100.0, 1000.0], [1200.0, 1000.0]])
    obs = observe(config, aebs, np.full((10, 2), 100.0))
    nb = split(config, obs[0])["neighbours"]
    # agent 0: agent 2 at 100 m, agent 1 at 150 m, agent 3 at exactly 200 m (inclusive)
    np.testing.assert_allclose(nb, [[0.5, 0.0, 1.0], [0.0, 0.75, 1.0], [1.0, 0.0, 1.0]], atol=1e-6)
    nb3 = split(config, obs[3])["neighbours"]
    # agent 3: agent 2 at 100 m, agent 0 at 200 m; agent 1 at sqrt(200^2 + 150^2) = 250 m is out of range
    np.testing.assert_allclose(nb3, [[-0.5, 0.0, 1.0], [-1.0, 0.0, 1.0], [0.0, 0.0, 0.0]], atol=1e-6)


def test_observations_lie_in_the_declared_spaces_and_checkers_pass():
    config = AeBSConfig(n_aebs=4, n_ues=40, obs_mode="local")
    par = MultiAeBSParallelEnv(config)
    parallel_api_test(par, num_cycles=60)
    check_env(MultiAeBSJointEnv(config), skip_render_check=True)
    sb3_check_env(MultiAeBSJointEnv(config), warn=False)
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(60):
        assert env.observation_space.contains(obs)
        obs, _, _, truncated, _ = env.step(rng.uniform(-1, 1, size=8))
        if truncated:
            obs, _ = env.reset()
    # all UEs on one AeBS: its count, load and rate share reach their bound M
    crowded = observe(config, [[1000, 1000], [100, 100], [1900, 100], [100, 1900]], np.full((40, 2), 1000.0))
    assert par.observation_space("aebs_0").contains(crowded[0].astype(np.float32))
    assert split(config, crowded[0])["load"] == pytest.approx(4.0)


def test_joint_and_parallel_local_observations_agree():
    config = AeBSConfig(n_aebs=3, n_ues=20, obs_mode="local")
    joint, par = MultiAeBSJointEnv(config), MultiAeBSParallelEnv(config)
    jo, _ = joint.reset(seed=4)
    po, _ = par.reset(seed=4)
    agents_obs, state = JointLayout.from_dict(joint.joint_layout).split_obs(jo)
    np.testing.assert_array_equal(agents_obs, np.stack([po[a] for a in par.agents]))
    np.testing.assert_array_equal(state, par.state())


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("obs_mode", "global", ValueError),
        ("obs_mode", 1, TypeError),
        ("sensing_range_m", 0.0, ValueError),
        ("sensing_range_m", -5.0, ValueError),
        ("sensing_range_m", float("nan"), ValueError),
        ("sensing_range_m", "far", TypeError),
        ("sensing_sectors", 0, ValueError),
        ("sensing_sectors", 65, ValueError),
        ("sensing_rings", 2.5, TypeError),
    ],
)
def test_bad_local_fields_name_the_field(field, value, error):
    with pytest.raises(error, match=field):
        AeBSConfig(**{"obs_mode": "local", field: value})


def test_visibility_bits_belong_to_the_paper_mode():
    with pytest.raises(ValueError, match="obs_visibility_bits"):
        AeBSConfig(obs_mode="local", obs_visibility_bits=True)


# ---------------------------------------------------------------------------------------------- the site hint
@pytest.mark.parametrize("hint, select", [("kmeans_snapped", "inertia"), ("kmeans_snapped_best", "objective")])
def test_site_hint_is_the_offset_to_the_heuristics_assigned_site_and_leads_there(hint, select):
    """site_hint: the last 4 features are (site - position) / area and clip(... / max_step_m) to the site the
    energy-aware heuristic assigns that AeBS, the k-means-snapped restart chosen as the hint says (the objective at
    the mean power for "kmeans_snapped_best"); following the fine part lands every AeBS on it."""
    from env import references as refs

    config = AeBSConfig(n_aebs=4, n_ues=30, site_hint=hint, max_step_m=50.0)
    plain = config.replace(site_hint="none")
    assert config.agent_obs_dim == plain.agent_obs_dim + 4
    env = MultiAeBSParallelEnv(config)
    obs, _ = env.reset(seed=3)
    sim = env.sim
    sites = refs.kmeans_snapped_layout(sim.ue_xy, config, np.random.default_rng(0), select=select)
    expected_site = sites[refs.assign_sites(sim.aebs_xy, sites)]
    controller = refs.EnergyAwareController(sites, config)
    np.testing.assert_allclose(controller.reset(sim.aebs_xy), expected_site)  # the heuristic's own assignment
    offset = expected_site - sim.aebs_xy
    for i, agent in enumerate(env.agents):
        row = obs[agent].astype(np.float64)
        np.testing.assert_allclose(row[-4:-2], offset[i] / config.area_m, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(row[-2:], np.clip(offset[i] / 50.0, -1.0, 1.0), rtol=1e-6, atol=1e-7)
    # the rest of the observation is the plain local one
    env_plain = MultiAeBSParallelEnv(plain)
    obs_plain, _ = env_plain.reset(seed=3)
    for agent in env.agents:
        np.testing.assert_array_equal(obs[agent][:-4], obs_plain[agent])
    low, high = sim.agent_observation_bounds()
    assert low.shape == (config.agent_obs_dim,) and np.all(low[-4:] == -1.0) and np.all(high[-4:] == 1.0)
    for _ in range(config.max_steps):
        obs, *_ = env.step({a: obs[a][-2:] for a in env.agents})
        if not env.agents:
            break
    np.testing.assert_allclose(sim.aebs_xy, expected_site, atol=1e-6)  # the sites are 1-1, so no collision
    for agent in env.agents:
        np.testing.assert_allclose(obs[agent][-4:], 0.0, atol=1e-6)


def test_site_hint_follows_a_resampled_layout_and_passes_the_api_checks():
    from env import references as refs

    config = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5, site_hint="kmeans_snapped", resample_ues=True)
    env = MultiAeBSJointEnv(config)
    check_env(env, skip_render_check=True)
    sb3_check_env(MultiAeBSJointEnv(config))
    parallel_api_test(MultiAeBSParallelEnv(config), num_cycles=10)
    hints = []
    for seed in (0, 1):
        env.reset(seed=seed)
        sim = env.sim
        sites = refs.hint_sites(sim.ue_xy, config)
        np.testing.assert_allclose(sim.site_xy, sites[refs.assign_sites(sim.aebs_xy, sites)])
        hints.append(sim.site_xy.copy())
    assert not np.allclose(hints[0], hints[1])  # a new layout, new sites


def test_the_best_hint_is_the_objectives_choice_among_the_same_restarts():
    """On the default scenario the two hints differ (the fixed layout's best-inertia restart is not its best
    snapped layout), and the best hint's sites have the higher hover EE at the mean power: they are chosen from
    the restarts that contain the inertia hint's."""
    from env import physics
    from env import references as refs

    config = AeBSConfig(site_hint="kmeans_snapped_best")
    ue = MultiAeBSJointEnv(config).sim.ue_xy
    best, plain = refs.hint_sites(ue, config), refs.hint_sites(ue, config.replace(site_hint="kmeans_snapped"))
    assert not np.allclose(best, plain)
    power = np.full(config.n_aebs, config.tx_power_mean_w)
    ee = [float(physics.evaluate_deployment(xy, ue, power, config).energy_efficiency) for xy in (best, plain)]
    assert ee[0] > ee[1]
    with pytest.raises(ValueError, match="hint_sites needs a config with a site_hint"):
        refs.hint_sites(ue, config.replace(site_hint="none"))


@pytest.mark.parametrize("hint, select", [("kmeans_snapped", "inertia"), ("kmeans_snapped_best", "objective")])
def test_hint_restarts_is_the_number_of_restarts_the_hint_chooses_from(hint, select):
    """hint_restarts=N: the hint's sites are those of N k-means restarts from the hint's seed, and the env's
    sites at reset are them, assigned."""
    from env import references as refs

    config = AeBSConfig(n_aebs=4, n_ues=30, site_hint=hint, hint_restarts=25)
    ue = MultiAeBSJointEnv(config).sim.ue_xy
    sites = refs.hint_sites(ue, config)
    expected = refs.kmeans_snapped_layout(ue, config, np.random.default_rng(0), n_init=25, select=select)
    np.testing.assert_array_equal(sites, expected)
    assert not np.array_equal(sites, refs.hint_sites(ue, config.replace(hint_restarts=1)))
    env = MultiAeBSJointEnv(config)
    env.reset(seed=2)
    np.testing.assert_array_equal(env.sim.site_xy, sites[refs.assign_sites(env.sim.aebs_xy, sites)])
    with pytest.raises(ValueError, match="hint_restarts=25 sets the hint's k-means restarts: it needs a site_hint"):
        AeBSConfig(n_aebs=4, n_ues=30, hint_restarts=25)


def test_site_hint_is_validated_and_off_by_default():
    assert AeBSConfig().site_hint == "none"
    with pytest.raises(ValueError, match="site_hint must be one of"):
        AeBSConfig(site_hint="optimizer")
    with pytest.raises(TypeError, match="site_hint must be a str"):
        AeBSConfig(site_hint=1)
    with pytest.raises(ValueError, match="site_hint='kmeans_snapped' applies to obs_mode='local' only"):
        AeBSConfig(site_hint="kmeans_snapped", obs_mode="paper")


def test_hint_residual_is_a_bounded_offset_around_the_move_onto_the_site():
    """hint_residual_m=R: the zero action flies every AeBS onto its hinted site and hovers there; a constant residual
    a holds it R * a per axis off its site; the residual never makes a move longer than max_step_m per axis."""
    config = AeBSConfig(n_aebs=4, n_ues=30, site_hint="kmeans_snapped", max_step_m=50.0, hint_residual_m=20.0,
                        max_steps=60)
    with pytest.raises(ValueError, match="hint_residual_m=20.0 is a residual.*needs a site_hint"):
        config.replace(site_hint="none")
    env = MultiAeBSParallelEnv(config)
    obs, _ = env.reset(seed=3)
    sim = env.sim
    sites = sim.site_xy.copy()
    start = sim.aebs_xy.copy()
    obs, *_ = env.step({a: np.ones(2, dtype=np.float32) for a in env.agents})
    step = sim.aebs_xy - start
    assert np.all(np.abs(step) <= 50.0 + 1e-9)  # the residual adds nothing beyond the speed limit
    # one step, exactly the residual transform: clip(clip(offset / 50, -1, 1) + 20 / 50 * 1, -1, 1) * 50
    expected = np.clip(np.clip((sites - start) / 50.0, -1, 1) + 0.4, -1, 1) * 50.0
    np.testing.assert_allclose(step, expected, atol=1e-9)
    env.reset(seed=3)
    residual = np.array([0.5, -1.0], dtype=np.float32)
    for _ in range(config.max_steps - 1):
        env.step({a: residual for a in env.agents})
    np.testing.assert_allclose(sim.aebs_xy - sites, np.tile([10.0, -20.0], (4, 1)), atol=1e-6)
    env.reset(seed=3)
    for _ in range(config.max_steps - 1):
        env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    np.testing.assert_allclose(sim.aebs_xy, sites, atol=1e-6)


def test_snapped_residual_hovers_above_the_ue_nearest_to_its_target():
    """hint_snap_to_ue: a constant residual a ends every AeBS on the UE nearest to its site + R * a (a brute-force
    search over the UEs), at most max_step_m per axis a step; the zero residual ends on the hinted site."""
    config = AeBSConfig(n_aebs=4, n_ues=30, site_hint="kmeans_snapped", max_step_m=50.0, hint_residual_m=400.0,
                        hint_snap_to_ue=True, max_steps=80, min_separation_m=1.0)
    with pytest.raises(ValueError, match="hint_snap_to_ue=True .* needs hint_residual_m > 0"):
        config.replace(hint_residual_m=0.0)
    env = MultiAeBSParallelEnv(config)
    for residual in (np.zeros(2), np.array([0.5, -0.25]), np.array([-1.0, 1.0])):
        env.reset(seed=3)
        sim = env.sim
        sites, ues = sim.site_xy.copy(), sim.ue_xy.copy()
        targets = sites + 400.0 * residual
        expected = np.array([ues[np.argmin(np.sum((ues - t) ** 2, axis=1))] for t in targets])
        for _ in range(config.max_steps - 1):
            before = sim.aebs_xy.copy()
            env.step({a: residual.astype(np.float32) for a in env.agents})
            assert np.all(np.abs(sim.aebs_xy - before) <= 50.0 + 1e-9)
        if len({tuple(x) for x in expected}) == len(expected):  # two AeBSs on one UE: C4 keeps one off it
            np.testing.assert_allclose(sim.aebs_xy, expected, atol=1e-6)
        if not residual.any():
            np.testing.assert_allclose(sim.aebs_xy, sites, atol=1e-6)


def test_the_move_acting_heuristic_refuses_an_env_of_residual_actions():
    """The energy-aware heuristic flies moves, which a hint_residual_m env would misread: both of its policies say so
    (its reference rows fly it in the same config with hint_residual_m=0)."""
    from env.evaluation import energy_aware_policy, energy_aware_vec_policy
    from env.vec_env import AeBSVecEnv

    config = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5, site_hint="kmeans_snapped", hint_residual_m=30.0)
    with pytest.raises(ValueError, match="hint_residual_m=30.0"):
        energy_aware_vec_policy(AeBSVecEnv(config, n_envs=2))
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="hint_residual_m=30.0"):
        energy_aware_policy(np.zeros((3, 2)))(obs, env)


def test_reference_flights_under_residual_actions_are_the_heuristic_flying_moves():
    from env.evaluation import reference_scores

    config = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5, site_hint="kmeans_snapped", hint_residual_m=30.0)
    kwargs = dict(n_episodes=1, seed=5, n_random_layouts=2, optimizer_starts=None)
    moves = reference_scores(config.replace(hint_residual_m=0.0), **kwargs)
    for residual_config in (config, config.replace(hint_snap_to_ue=True)):
        residual = reference_scores(residual_config, **kwargs)
        for key in ("heuristic_kmeans_deployment_ee_mbit_per_j", "heuristic_kmeans_episode_ee_mbit_per_j",
                    "kmeans_snapped_ee_mbit_per_j"):
            np.testing.assert_array_equal(getattr(residual, key), getattr(moves, key))


@pytest.mark.parametrize("objective", ["ee", "ee_qos"])
def test_the_hint_baseline_shifts_every_reward_by_the_sites_hover_objective(objective):
    """reward_baseline="hint": every step's reward is the plain reward (same seed, same actions) minus the hover
    objective of the episode's hinted sites at its powers, recomputed here from the physics; hovering on the sites
    is worth exactly 0."""
    from env.qos import objective_value

    plain = AeBSConfig(n_aebs=4, n_ues=30, site_hint="kmeans_snapped_best", hint_residual_m=25.0, max_steps=40,
                       objective=objective)
    shifted = MultiAeBSParallelEnv(plain.replace(reward_baseline="hint"))
    base = MultiAeBSParallelEnv(plain)
    rng = np.random.default_rng(0)
    for seed in (3, 4):
        shifted.reset(seed=seed)
        base.reset(seed=seed)
        sim = shifted.sim
        hover = evaluate_deployment(sim.site_xy, sim.ue_xy, sim.tx_power_w, shifted.config)
        expected = float(objective_value(hover.energy_efficiency, hover.rate_shortfall, shifted.config)) * 1e-6
        assert sim.reward_baseline_mbit_per_j == pytest.approx(expected, rel=1e-12)
        assert base.sim.reward_baseline_mbit_per_j == 0.0
        for _ in range(5):
            action = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in shifted.agents}
            _, r_shifted, *_ = shifted.step(action)
            _, r_base, *_ = base.step(action)
            for a in shifted.agents:
                assert r_shifted[a] == pytest.approx(r_base[a] - expected, abs=1e-12)
        zero = {a: np.zeros(2, dtype=np.float32) for a in shifted.agents}
        for _ in range(plain.max_steps - 6):
            _, r_shifted, *_ = shifted.step(zero)
        assert abs(r_shifted[shifted.agents[0]]) < 1e-9  # on the sites, at hover: what the teacher earns


def test_the_hint_baseline_is_validated():
    assert AeBSConfig().reward_baseline == "none"
    with pytest.raises(ValueError, match="reward_baseline must be one of"):
        AeBSConfig(site_hint="kmeans_snapped", reward_baseline="kmeans")
    with pytest.raises(ValueError, match="reward_baseline='hint' .* needs a site_hint"):
        AeBSConfig(reward_baseline="hint")
    with pytest.raises(ValueError, match="reward_baseline='hint' shifts the team reward.*agent_reward='difference'"):
        AeBSConfig(site_hint="kmeans_snapped", reward_baseline="hint", agent_reward="difference")
