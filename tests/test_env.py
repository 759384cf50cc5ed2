"""The Dec-POMDP of docs/MODEL.md §6 through its two front ends (PettingZoo ParallelEnv and Gymnasium joint env)."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from env import ENV_ID, SCENARIOS, AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv, parallel_env
from env.physics import evaluate_deployment, propulsion_power
from env.sampling import pairwise_distance_m, sample_ues
from sb3_hcmix.layout import JointLayout

SMALL = AeBSConfig(n_aebs=3, n_ues=20, obs_mode="paper")  # these tests pin the paper's observation (docs/MODEL.md §6)
INFO_KEYS = {"capacity_mbps", "power_w", "energy_j", "ee_mbit_per_j", "collisions"}


# ============================================================================================== helpers
def joint_step(env: MultiAeBSJointEnv, actions) -> tuple:
    return env.step(np.asarray(actions, dtype=np.float64).reshape(-1))


def par_step(env: MultiAeBSParallelEnv, actions) -> tuple:
    acts = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
    return env.step({a: acts[i] for i, a in enumerate(env.agents)})


def place(env, xy) -> None:
    """Put the AeBSs at ``xy`` (separated layout) and refresh observations with a zero-action step."""
    env.sim.aebs_xy = np.array(xy, dtype=np.float64)
    zeros = np.zeros((env.config.n_aebs, 2))
    if isinstance(env, MultiAeBSParallelEnv):
        out = par_step(env, zeros)
        assert not any(out[4][a]["collisions"] for a in out[4])
    else:
        out = joint_step(env, zeros)
        assert out[4]["collisions"] == 0
    np.testing.assert_array_equal(env.aebs_xy, xy)


def make_joint(**kwargs) -> MultiAeBSJointEnv:
    env = MultiAeBSJointEnv(SMALL.replace(**kwargs))
    env.reset(seed=0)
    return env


def make_par(**kwargs) -> MultiAeBSParallelEnv:
    env = MultiAeBSParallelEnv(SMALL.replace(**kwargs))
    env.reset(seed=0)
    return env


def expected_propulsion(speeds) -> float:
    return float(sum(float(propulsion_power(v)) for v in speeds))


# ============================================================================================== API checkers
def test_pettingzoo_parallel_api_test():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(MultiAeBSParallelEnv(SMALL), num_cycles=120)
    parallel_api_test(MultiAeBSParallelEnv(SMALL.replace(obs_visibility_bits=True, resample_ues=True)), num_cycles=60)


def test_pettingzoo_parallel_seed_test():
    # NB: pettingzoo 1.27's parallel seed test stops after one step (it calls any() on a dict of agents);
    # test_same_seed_same_episode_bit_for_bit below covers whole episodes.
    from pettingzoo.test import parallel_seed_test

    parallel_seed_test(lambda: MultiAeBSParallelEnv(SMALL))


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the unbounded P_m / P_mean state entry
        check_env(MultiAeBSJointEnv(SMALL))
        check_env(gymnasium.make(ENV_ID, n_aebs=3, n_ues=20, render_mode="rgb_array").unwrapped)


def test_sb3_env_checker():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(MultiAeBSJointEnv(SMALL), warn=True)


def test_gymnasium_make_with_fields_and_with_config():
    env = gymnasium.make(ENV_ID, n_aebs=3, n_ues=20, obs_mode="paper")
    obs, info = env.reset(seed=0)
    assert env.unwrapped.config == SMALL
    assert obs.shape == env.observation_space.shape == (3 * 6 + 12,)
    assert env.action_space.shape == (6,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert np.isfinite(reward) and INFO_KEYS <= set(info)
    env.close()

    cfg = AeBSConfig(n_aebs=4, n_ues=30, scenario="suburban", obs_mode="paper")
    env = gymnasium.make(ENV_ID, config=cfg)
    assert env.unwrapped.config == cfg
    assert env.reset(seed=1)[0].shape == (4 * 8 + 16,)
    assert gymnasium.make(ENV_ID, config=cfg.to_dict()).unwrapped.config == cfg
    with pytest.raises(ValueError):
        gymnasium.make(ENV_ID, config=cfg, n_aebs=3)
    with pytest.raises(ValueError, match="n_aebs"):
        gymnasium.make(ENV_ID, n_aebs=0)


def test_spaces_and_agents():
    env = MultiAeBSParallelEnv(SMALL)
    assert env.possible_agents == ["aebs_0", "aebs_1", "aebs_2"]
    for agent in env.possible_agents:
        assert env.observation_space(agent).shape == (6,)
        assert env.action_space(agent).shape == (2,)
        assert env.action_space(agent).low.min() == -1.0 and env.action_space(agent).high.max() == 1.0
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(env.possible_agents) == set(env.agents)
    assert env.state().shape == env.state_space.shape == (12,)
    assert parallel_env(SMALL).possible_agents == env.possible_agents
    joint = MultiAeBSJointEnv(SMALL)
    assert joint.action_space.shape == (6,) and joint.observation_space.shape == (30,)
    # a plain dict (env never imports the plugin), the sizes of sb3_hcmix.JointLayout
    assert joint.joint_layout == {"n_agents": 3, "agent_obs_dim": 6, "agent_action_dim": 2, "state_dim": 12}
    assert JointLayout.from_dict(joint.joint_layout).obs_dim == 30
    assert JointLayout.from_dict(joint.joint_layout).action_dim == 6


def test_default_config_and_type_check():
    assert MultiAeBSParallelEnv().config == AeBSConfig()
    assert MultiAeBSJointEnv().config == AeBSConfig()
    with pytest.raises(TypeError):
        MultiAeBSJointEnv({"n_aebs": 3})
    with pytest.raises(TypeError):
        MultiAeBSParallelEnv({"n_aebs": 3})


# ============================================================================================== observations
def test_observation_semantics():
    env = make_par(n_aebs=4)
    xy = np.array([[500.0, 500.0], [700.0, 500.0], [500.0, 700.001], [600.0, 800.0]])
    # A0-A1 exactly 200 m (visible), A0-A2 200.001 m (not), A2-A3 141 m (visible), the rest > 280 m.
    env.sim.aebs_xy = xy.copy()
    obs = par_step(env, np.zeros((4, 2)))[0]
    p = (xy / 2000.0).astype(np.float32)
    z = np.zeros(2, np.float32)
    expected = {
        "aebs_0": [p[0], p[1], z, z],
        "aebs_1": [p[1], p[0], z, z],
        "aebs_2": [p[2], z, z, p[3]],
        "aebs_3": [p[3], z, z, p[2]],
    }
    for agent, slots in expected.items():
        assert obs[agent].dtype == np.float32
        np.testing.assert_array_equal(obs[agent], np.concatenate(slots), err_msg=agent)
        assert env.observation_space(agent).contains(obs[agent])


@pytest.mark.parametrize(
    ("offset", "visible"),
    [((200.0, 0.0), True), ((0.0, 200.0), True), ((120.0, 160.0), True), ((200.0001, 0.0), False),
     ((141.43, 141.43), False), ((10.0, 0.0), True)],
)
def test_observation_range_is_inclusive(offset, visible):
    env = make_par(n_aebs=2)
    xy = np.array([[800.0, 800.0], [800.0 + offset[0], 800.0 + offset[1]]])
    env.sim.aebs_xy = xy.copy()
    obs = par_step(env, np.zeros((2, 2)))[0]
    seen = obs["aebs_0"][2:]
    if visible:
        np.testing.assert_array_equal(seen, (xy[1] / 2000.0).astype(np.float32))
    else:
        np.testing.assert_array_equal(seen, [0.0, 0.0])
    np.testing.assert_array_equal(obs["aebs_0"][:2], (xy[0] / 2000.0).astype(np.float32))


def test_observation_visibility_bits():
    env = make_par(n_aebs=4, obs_visibility_bits=True)
    xy = np.array([[500.0, 500.0], [700.0, 500.0], [500.0, 700.001], [600.0, 800.0]])
    env.sim.aebs_xy = xy.copy()
    obs = par_step(env, np.zeros((4, 2)))[0]
    assert obs["aebs_0"].shape == (8 + 3,)
    np.testing.assert_array_equal(obs["aebs_0"][8:], [1, 0, 0])
    np.testing.assert_array_equal(obs["aebs_1"][8:], [1, 0, 0])
    np.testing.assert_array_equal(obs["aebs_2"][8:], [0, 0, 1])
    np.testing.assert_array_equal(obs["aebs_3"][8:], [0, 0, 1])
    for agent in env.agents:
        assert env.observation_space(agent).contains(obs[agent])


def test_observation_range_option():
    env = make_par(n_aebs=2, obs_range_m=50.0)
    env.sim.aebs_xy = np.array([[800.0, 800.0], [900.0, 800.0]])
    obs = par_step(env, np.zeros((2, 2)))[0]
    np.testing.assert_array_equal(obs["aebs_0"][2:], [0.0, 0.0])


# ============================================================================================== actions
@pytest.mark.parametrize("front", ["joint", "parallel"])
def test_actions_scale_to_100_m_per_axis(front):
    env = make_joint(n_aebs=2) if front == "joint" else make_par(n_aebs=2)
    step = joint_step if front == "joint" else par_step
    place(env, [[1000.0, 1000.0], [500.0, 500.0]])
    out = step(env, [[0.5, -0.25], [1.0, 1.0]])
    np.testing.assert_allclose(env.aebs_xy, [[1050.0, 975.0], [600.0, 600.0]], rtol=0, atol=1e-9)
    info = out[4] if front == "joint" else out[4]["aebs_0"]
    speeds = [math.hypot(50.0, 25.0), math.hypot(100.0, 100.0)]
    assert info["propulsion_power_w"] == pytest.approx(expected_propulsion(speeds), rel=1e-12)


def test_moves_clip_at_the_border_and_speed_is_realised_displacement():
    env = make_joint(n_aebs=2)
    place(env, [[1990.0, 10.0], [1000.0, 1000.0]])
    info = joint_step(env, [[1.0, -1.0], [0.0, 0.0]])[4]
    np.testing.assert_array_equal(env.aebs_xy, [[2000.0, 0.0], [1000.0, 1000.0]])
    assert info["mean_speed_mps"] == pytest.approx(math.hypot(10.0, 10.0) / 2)
    assert info["propulsion_power_w"] == pytest.approx(expected_propulsion([math.hypot(10.0, 10.0), 0.0]), rel=1e-12)


def test_speed_divides_by_dt():
    env = make_joint(n_aebs=2, dt_s=5.0)
    place(env, [[1000.0, 1000.0], [500.0, 500.0]])
    info = joint_step(env, [[0.6, 0.8], [0.0, 0.0]])[4]  # 100 m in 5 s
    assert info["propulsion_power_w"] == pytest.approx(expected_propulsion([20.0, 0.0]), rel=1e-12)
    assert info["energy_j"] == pytest.approx(5.0 * info["power_w"], rel=1e-12)


def test_out_of_range_finite_actions_are_clipped():
    a, b = make_joint(n_aebs=2), make_joint(n_aebs=2)
    for env in (a, b):
        place(env, [[1000.0, 1000.0], [500.0, 500.0]])
    ra = joint_step(a, [[3.0, -7.0], [1e6, 0.2]])
    rb = joint_step(b, [[1.0, -1.0], [1.0, 0.2]])
    np.testing.assert_array_equal(a.aebs_xy, b.aebs_xy)
    np.testing.assert_array_equal(ra[0], rb[0])
    assert ra[1] == rb[1]


@pytest.mark.parametrize(
    "bad", [[np.nan, 0, 0, 0, 0, 0], [np.inf, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, -np.inf], np.zeros(5), np.zeros(7),
            np.zeros((2, 3)), "left", None],
)
def test_joint_bad_actions_raise(bad):
    env = make_joint()
    with pytest.raises(ValueError):
        env.step(bad)


def test_joint_accepts_matrix_actions():
    a, b = make_joint(), make_joint()
    act = np.array([[0.1, 0.2], [-0.3, 0.4], [0.5, -0.6]])
    np.testing.assert_array_equal(a.step(act)[0], b.step(act.ravel())[0])


@pytest.mark.parametrize(
    "bad",
    [
        {"aebs_0": [0, 0], "aebs_1": [0, 0]},  # missing agent
        {"aebs_0": [0, 0], "aebs_1": [0, 0], "aebs_2": [0, 0], "aebs_7": [0, 0]},  # unknown agent
        {"aebs_0": [0, 0], "aebs_1": [0, 0], "aebs_2": [np.nan, 0]},
        {"aebs_0": [0, 0], "aebs_1": [0, 0], "aebs_2": [np.inf, 0]},
        {"aebs_0": [0, 0], "aebs_1": [0, 0], "aebs_2": [0, 0, 0]},
    ],
)
def test_parallel_bad_actions_raise(bad):
    env = make_par()
    with pytest.raises(ValueError):
        env.step(bad)


def test_parallel_accepts_lists_and_size_2_arrays():
    a, b = make_par(), make_par()
    act = np.array([[0.125, 0.25], [-0.375, 0.5], [0.625, -0.75]])  # exact in float32
    out_a = a.step({"aebs_0": [0.125, 0.25], "aebs_1": act[1].reshape(1, 2), "aebs_2": act[2].astype(np.float32)})
    out_b = par_step(b, act)
    np.testing.assert_array_equal(a.aebs_xy, b.aebs_xy)
    assert out_a[1] == out_b[1]


def test_parallel_step_needs_a_dict_and_a_live_episode():
    env = make_par()
    with pytest.raises(TypeError):
        env.step(np.zeros(6))
    with pytest.raises(RuntimeError):
        MultiAeBSParallelEnv(SMALL).step({})


# ============================================================================================== collisions (C4)
@pytest.mark.parametrize("penalty", [1.0, 2.5, 0.0])
def test_collision_reverts_and_penalises(penalty):
    env = make_joint(n_aebs=3, collision_penalty=penalty)
    start = np.array([[500.0, 500.0], [600.0, 500.0], [1500.0, 1500.0]])
    place(env, start)
    obs, reward, terminated, truncated, info = joint_step(env, [[0.5, 0.0], [-0.5, 0.0], [0.3, 0.3]])
    np.testing.assert_allclose(env.aebs_xy, [[500.0, 500.0], [600.0, 500.0], [1530.0, 1530.0]], atol=1e-9)
    assert info["collisions"] == 1
    assert reward == info["ee_mbit_per_j"] - penalty * 1
    # the reverted AeBSs did not move: only the third one pays for flight
    assert info["propulsion_power_w"] == pytest.approx(expected_propulsion([0.0, 0.0, math.hypot(30, 30)]), rel=1e-12)


def test_collision_chain_resolves():
    env = make_joint(n_aebs=4)
    start = np.array([[500.0, 500.0], [600.0, 500.0], [700.0, 500.0], [1500.0, 1500.0]])
    place(env, start)
    # A0 and A1 meet at 550; A2 takes A1's old spot, which A1 reverts to: A2 must revert too.
    _, reward, _, _, info = joint_step(env, [[0.5, 0.0], [-0.5, 0.0], [-1.0, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(env.aebs_xy[:3], start[:3])
    np.testing.assert_allclose(env.aebs_xy[3], [1500.0, 1550.0])
    assert info["collisions"] == 1  # attempted pairs among the proposed positions
    assert reward == info["ee_mbit_per_j"] - 1.0
    d = pairwise_distance_m(env.aebs_xy)
    assert d[~np.eye(4, dtype=bool)].min() >= env.config.min_separation_m


def test_collision_pairs_are_counted():
    env = make_joint(n_aebs=3)
    place(env, [[500.0, 500.0], [600.0, 500.0], [550.0, 600.0]])
    _, reward, _, _, info = joint_step(env, [[0.5, 0.0], [-0.5, 0.0], [0.0, -1.0]])  # all three meet at (550, 500)
    assert info["collisions"] == 3
    assert reward == pytest.approx(info["ee_mbit_per_j"] - 3.0, abs=1e-12)
    np.testing.assert_array_equal(env.aebs_xy, [[500.0, 500.0], [600.0, 500.0], [550.0, 600.0]])


def test_exactly_min_separation_is_not_a_collision():
    env = make_joint(n_aebs=2)
    place(env, [[500.0, 500.0], [600.0, 500.0]])
    info = joint_step(env, [[0.45, 0.0], [-0.45, 0.0]])[4]  # 545 and 555: 10 m apart
    assert info["collisions"] == 0
    np.testing.assert_allclose(env.aebs_xy, [[545.0, 500.0], [555.0, 500.0]])


@pytest.mark.timeout(30)
def test_collision_handling_terminates_on_a_hand_placed_infeasible_layout():
    env = make_joint(n_aebs=3)
    env.sim.aebs_xy = np.array([[500.0, 500.0], [505.0, 500.0], [1500.0, 1500.0]])  # 5 m < d_min apart
    info = joint_step(env, [[0.0, 0.0], [0.0, 0.0], [0.5, 0.0]])[4]
    assert info["collisions"] == 1
    np.testing.assert_allclose(env.aebs_xy, [[500.0, 500.0], [505.0, 500.0], [1550.0, 1500.0]])


def test_parallel_collision_reward_is_shared():
    env = make_par(n_aebs=3)
    place(env, [[500.0, 500.0], [600.0, 500.0], [1500.0, 1500.0]])
    _, rewards, _, _, infos = par_step(env, [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    assert len(set(rewards.values())) == 1
    assert rewards["aebs_2"] == infos["aebs_2"]["ee_mbit_per_j"] - 1.0
    assert all(i["collisions"] == 1 for i in infos.values())


def test_boundary_penalty_option():
    env = make_joint(n_aebs=2, boundary_penalty=0.5)
    place(env, [[1990.0, 1000.0], [500.0, 500.0]])
    _, reward, _, _, info = joint_step(env, [[1.0, 0.0], [0.0, 0.0]])  # 90 m cut off by the border
    assert reward == pytest.approx(info["ee_mbit_per_j"] - 0.5 * 90.0 / 100.0, rel=1e-12)


# ============================================================================================== reward, info, episode
def test_reward_is_info_ee_and_info_matches_the_physics():
    env = make_joint()
    rng = np.random.default_rng(5)
    for _ in range(20):
        before = env.aebs_xy.copy()
        _, reward, _, _, info = env.step(rng.uniform(-0.3, 0.3, 6))
        assert INFO_KEYS <= set(info)
        if info["collisions"] == 0:
            assert reward == info["ee_mbit_per_j"]
        else:
            assert reward == info["ee_mbit_per_j"] - info["collisions"]
        speed = np.linalg.norm(env.aebs_xy - before, axis=1) / env.config.dt_s
        m = evaluate_deployment(env.aebs_xy, env.ue_xy, env.tx_power_w, env.config, speed_mps=speed)
        assert info["capacity_mbps"] == pytest.approx(float(m.capacity_bps) * 1e-6, rel=1e-12)
        assert info["power_w"] == pytest.approx(float(m.total_power_w), rel=1e-12)
        assert info["energy_j"] == pytest.approx(float(m.total_power_w) * env.config.dt_s, rel=1e-12)
        assert info["ee_mbit_per_j"] == pytest.approx(info["capacity_mbps"] / info["power_w"], rel=1e-12)


def test_reset_info_has_the_keys_and_hover_values():
    env = MultiAeBSJointEnv(SMALL)
    _, info = env.reset(seed=3)
    assert INFO_KEYS <= set(info) and info["collisions"] == 0
    m = evaluate_deployment(env.aebs_xy, env.ue_xy, env.tx_power_w, env.config)
    assert info["ee_mbit_per_j"] == pytest.approx(float(m.energy_efficiency) * 1e-6, rel=1e-12)
    _, infos = MultiAeBSParallelEnv(SMALL).reset(seed=3)
    assert all(INFO_KEYS <= set(i) for i in infos.values())


def test_truncation_after_max_steps_never_termination():
    env = MultiAeBSParallelEnv(SMALL)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for t in range(1, 51):
        _, _, terms, truncs, _ = par_step(env, rng.uniform(-1, 1, (3, 2)))
        assert not any(terms.values())
        assert all(v == (t == 50) for v in truncs.values()), t
        assert set(truncs) == set(env.possible_agents)
    assert env.agents == []
    env.reset(seed=1)
    assert env.agents == env.possible_agents

    joint = MultiAeBSJointEnv(SMALL.replace(max_steps=7))
    joint.reset(seed=0)
    flags = [joint.step(joint.action_space.sample())[2:4] for _ in range(7)]
    assert flags == [(False, False)] * 6 + [(False, True)]


def test_joint_env_time_limit_default_50():
    env = MultiAeBSJointEnv(SMALL)
    env.reset(seed=0)
    truncs = [env.step(np.zeros(6))[3] for _ in range(50)]
    assert truncs[-1] and not any(truncs[:-1])


# ============================================================================================== state
@pytest.mark.parametrize("resample", [False, True])
def test_state_layout(resample):
    cfg = SMALL.replace(resample_ues=resample, n_ues=37)
    env = MultiAeBSParallelEnv(cfg)
    env.reset(seed=4)
    par_step(env, np.full((3, 2), 0.2))
    s = env.state()
    assert s.dtype == np.float32 and s.shape == (cfg.state_dim,) == (12 + (100 if resample else 0),)
    m = evaluate_deployment(env.aebs_xy, env.ue_xy, env.tx_power_w, cfg)
    expected = [env.aebs_xy.ravel() / 2000.0, env.tx_power_w / 20.0, m.ues_per_aebs / 37.0]
    if resample:
        edges = np.linspace(0.0, 2000.0, 11)
        hist = np.histogram2d(env.ue_xy[:, 0], env.ue_xy[:, 1], bins=(edges, edges))[0]
        expected.append(hist.ravel() / 37.0)
        assert s[12:].sum() == pytest.approx(1.0, abs=1e-6)
        # bin (i, j) counts x in [200 i, 200 i + 200), y in [200 j, 200 j + 200)
        i, j = (env.ue_xy[0] // 200).astype(int).clip(0, 9)
        assert s[12 + 10 * i + j] > 0
    np.testing.assert_allclose(s, np.concatenate(expected).astype(np.float32), rtol=1e-6)
    assert s[9:12].sum() == pytest.approx(1.0, abs=1e-6)
    assert env.state_space.contains(s)


def test_joint_observation_is_agent_obs_then_state():
    cfg = SMALL.replace(resample_ues=True, obs_visibility_bits=True)
    joint, par = MultiAeBSJointEnv(cfg), MultiAeBSParallelEnv(cfg)
    jobs, _ = joint.reset(seed=11)
    pobs, _ = par.reset(seed=11)
    rng = np.random.default_rng(2)
    for _ in range(5):
        agent_obs, state = JointLayout.from_dict(joint.joint_layout).split_obs(jobs)
        assert agent_obs.shape == (3, cfg.agent_obs_dim) and state.shape == (cfg.state_dim,)
        np.testing.assert_array_equal(agent_obs, np.stack([pobs[a] for a in par.possible_agents]))
        np.testing.assert_array_equal(state, joint.state())
        np.testing.assert_array_equal(state, par.state())
        np.testing.assert_array_equal(jobs, np.concatenate([agent_obs.ravel(), state]))
        act = rng.uniform(-1, 1, (3, 2))
        jobs = joint_step(joint, act)[0]
        pobs = par_step(par, act)[0]
        assert joint.observation_space.contains(jobs)


# ============================================================================================== seeding
def run_episode(env, seed: int, actions: np.ndarray) -> dict:
    obs, _ = env.reset(seed=seed)
    record = {"obs": [np.array(obs)], "xy": [env.aebs_xy.copy()], "tx": env.tx_power_w.copy(), "ue": env.ue_xy.copy(),
              "reward": [], "info": []}
    for act in actions:
        obs, reward, _, truncated, info = env.step(act)
        record["obs"].append(np.array(obs))
        record["xy"].append(env.aebs_xy.copy())
        record["reward"].append(reward)
        record["info"].append(info)
        if truncated:
            break
    return record


def test_same_seed_same_episode_bit_for_bit():
    cfg = AeBSConfig(n_aebs=5, n_ues=40)
    actions = np.random.default_rng(9).uniform(-1.2, 1.2, (cfg.max_steps, 10))
    a = run_episode(MultiAeBSJointEnv(cfg), 123, actions)
    b = run_episode(MultiAeBSJointEnv(cfg), 123, actions)
    assert len(a["reward"]) == cfg.max_steps
    np.testing.assert_array_equal(a["tx"], b["tx"])
    np.testing.assert_array_equal(a["ue"], b["ue"])
    for key in ("obs", "xy"):
        for x, y in zip(a[key], b[key]):
            np.testing.assert_array_equal(x, y)
    assert a["reward"] == b["reward"]  # exact float equality
    assert a["info"] == b["info"]
    # re-seeding the same env replays too
    env = MultiAeBSJointEnv(cfg)
    run_episode(env, 5, actions[:3])
    c = run_episode(env, 123, actions)
    assert c["reward"] == a["reward"]


def test_parallel_same_seed_same_episode():
    cfg = AeBSConfig(n_aebs=4, n_ues=30)
    actions = np.random.default_rng(1).uniform(-1, 1, (cfg.max_steps, 4, 2))
    runs = []
    for _ in range(2):
        env = MultiAeBSParallelEnv(cfg)
        obs, _ = env.reset(seed=77)
        rec = [obs]
        while env.agents:
            out = par_step(env, actions[env.sim.t])
            rec.append((out[0], out[1], env.aebs_xy.copy()))
        runs.append(rec)
    assert len(runs[0]) == cfg.max_steps + 1
    for x, y in zip(*runs):
        for u, v in zip(x if isinstance(x, tuple) else (x,), y if isinstance(y, tuple) else (y,)):
            if isinstance(u, dict):
                assert u.keys() == v.keys()
                for k in u:
                    np.testing.assert_array_equal(u[k], v[k])
            else:
                np.testing.assert_array_equal(u, v)


def test_different_seeds_differ_but_ue_layout_is_fixed():
    env = MultiAeBSJointEnv(SMALL)
    env.reset(seed=1)
    xy1, tx1, ue1 = env.aebs_xy.copy(), env.tx_power_w.copy(), env.ue_xy.copy()
    env.reset(seed=2)
    assert not np.array_equal(xy1, env.aebs_xy)
    assert not np.array_equal(tx1, env.tx_power_w)
    np.testing.assert_array_equal(ue1, env.ue_xy)  # fixed per env (ue_seed), not per reset
    env.reset()
    np.testing.assert_array_equal(ue1, env.ue_xy)
    np.testing.assert_array_equal(ue1, sample_ues(SMALL, np.random.default_rng(SMALL.ue_seed)))
    other = MultiAeBSJointEnv(SMALL.replace(ue_seed=1))
    other.reset(seed=1)
    assert not np.array_equal(ue1, other.ue_xy)
    np.testing.assert_array_equal(MultiAeBSParallelEnv(SMALL).ue_xy, ue1)


def test_resample_ues_changes_the_layout_per_reset():
    env = MultiAeBSJointEnv(SMALL.replace(resample_ues=True))
    env.reset(seed=1)
    ue1 = env.ue_xy.copy()
    env.reset(seed=2)
    assert not np.array_equal(ue1, env.ue_xy)
    env.reset(seed=1)
    np.testing.assert_array_equal(ue1, env.ue_xy)


def test_reset_draws_separated_positions_and_spec_powers():
    cfg = AeBSConfig(n_aebs=10, min_separation_m=150.0)
    env = MultiAeBSParallelEnv(cfg)
    powers = []
    for seed in range(100):
        env.reset(seed=seed)
        d = pairwise_distance_m(env.aebs_xy)
        assert d[~np.eye(10, dtype=bool)].min() >= 150.0
        assert np.all((env.aebs_xy >= 0.0) & (env.aebs_xy <= 2000.0))
        powers.append(env.tx_power_w.copy())
    powers = np.concatenate(powers)
    assert powers.mean() == pytest.approx(20.0, abs=0.25)
    assert powers.std() == pytest.approx(2.0, abs=0.2)
    assert powers.min() >= cfg.tx_power_min_w
    env = MultiAeBSParallelEnv(AeBSConfig(n_aebs=3, tx_power_mean_w=0.5, tx_power_std_w=5.0))
    env.reset(seed=0)
    assert env.tx_power_w.min() >= 0.1  # truncated at tx_power_min_w


# ============================================================================================== rendering
@pytest.mark.parametrize("cls", [MultiAeBSJointEnv, MultiAeBSParallelEnv])
def test_render_rgb_array(cls):
    env = cls(SMALL, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.shape[0] > 100
    if cls is MultiAeBSJointEnv:
        env.step(np.ones(6))
    else:
        par_step(env, np.ones((3, 2)))
    img2 = env.render()
    assert img2.shape == img.shape and not np.array_equal(img, img2)
    env.close()


@pytest.mark.parametrize("cls", [MultiAeBSJointEnv, MultiAeBSParallelEnv])
def test_render_mode_validation(cls):
    with pytest.raises(ValueError, match="render_mode"):
        cls(SMALL, render_mode="ascii")
    env = cls(SMALL)
    env.reset(seed=0)
    assert env.render() is None


# ============================================================================================== hypothesis
@st.composite
def small_configs(draw):
    kwargs = dict(
        scenario=draw(st.sampled_from(sorted(SCENARIOS))),
        n_aebs=draw(st.integers(1, 6)),
        n_ues=draw(st.integers(1, 30)),
        n_beams=draw(st.integers(1, 8)),
        tx_power_mean_w=draw(st.floats(0.5, 60.0)),
        tx_power_std_w=draw(st.floats(0.0, 10.0)),
        area_m=draw(st.floats(100.0, 4000.0)),
        max_step_m=draw(st.floats(1.0, 500.0)),
        obs_range_m=draw(st.floats(1.0, 1000.0)),
        dt_s=draw(st.floats(0.1, 10.0)),
        max_steps=draw(st.integers(1, 6)),
        min_separation_m=draw(st.floats(0.0, 30.0)),
        pc_mode=draw(st.sampled_from(["per_ue", "active_beams", "per_bs"])),
        eta_mode=draw(st.sampled_from(["corrected", "literal"])),
        idle_aebs_transmit=draw(st.booleans()),
        resample_ues=draw(st.booleans()),
        obs_visibility_bits=draw(st.booleans()),
        collision_penalty=draw(st.floats(0.0, 5.0)),
        boundary_penalty=draw(st.floats(0.0, 2.0)),
    )
    try:
        return AeBSConfig(**kwargs)
    except ValueError:
        assume(False)


finite_action = st.one_of(st.floats(-1.0, 1.0), st.floats(-1e6, 1e6), st.sampled_from([-1.0, 0.0, 1.0]))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(cfg=small_configs(), data=st.data())
def test_hypothesis_random_configs_and_actions_stay_finite(cfg, data):
    env = MultiAeBSJointEnv(cfg)
    obs, info = env.reset(seed=data.draw(st.integers(0, 2**16)))
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    n = 2 * cfg.n_aebs
    for _ in range(cfg.max_steps):
        act = np.array(data.draw(st.lists(finite_action, min_size=n, max_size=n)))
        obs, reward, terminated, truncated, info = env.step(act)
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
        assert math.isfinite(reward) and not terminated
        assert all(math.isfinite(float(v)) for v in info.values())
        assert np.all((env.aebs_xy >= 0.0) & (env.aebs_xy <= cfg.area_m))
        if cfg.n_aebs > 1:
            d = pairwise_distance_m(env.aebs_xy)
            assert d[~np.eye(cfg.n_aebs, dtype=bool)].min() >= cfg.min_separation_m
    assert truncated


# ============================================================================================== SB3
def test_sb3_ddpg_trains_on_the_joint_env():
    import torch
    from stable_baselines3 import DDPG

    torch.set_num_threads(1)
    env = MultiAeBSJointEnv(AeBSConfig(n_aebs=2, n_ues=10, max_steps=10))
    model = DDPG("MlpPolicy", env, learning_starts=50, batch_size=32, buffer_size=1_000, train_freq=1,
                 policy_kwargs={"net_arch": [16, 16]}, seed=0, verbose=0)
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
    assert np.isfinite(env.step(action)[1])


# ============================================================================================== issue 12
def test_complex_actions_are_refused_by_both_envs():
    import warnings

    cfg = AeBSConfig(n_aebs=2, n_ues=5, max_steps=3)
    joint = MultiAeBSJointEnv(cfg)
    joint.reset(seed=0)
    parallel = MultiAeBSParallelEnv(cfg)
    parallel.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way either
        for action in (np.array([0.1 + 1j, 0, 0, 0]), [0.5j, 0.0, 0.0, 0.0]):
            with pytest.raises(ValueError, match="real numbers"):
                joint.step(action)
        with pytest.raises(ValueError, match="real numbers"):
            parallel.step({a: np.array([1j, 0]) for a in parallel.agents})


def test_joint_env_refuses_to_step_a_finished_episode_like_the_parallel_env():
    cfg = AeBSConfig(n_aebs=2, n_ues=5, max_steps=2)
    joint, parallel = MultiAeBSJointEnv(cfg), MultiAeBSParallelEnv(cfg)
    joint.reset(seed=0)
    parallel.reset(seed=0)
    for _ in range(cfg.max_steps):
        truncated = joint.step(np.zeros(4))[3]
        parallel.step({a: np.zeros(2) for a in parallel.agents})
    assert truncated
    for env, action in ((joint, np.zeros(4)), (parallel, {a: np.zeros(2) for a in parallel.possible_agents})):
        with pytest.raises(RuntimeError, match="finished episode"):
            env.step(action)
    joint.reset(seed=1)
    joint.step(np.zeros(4))  # a reset starts a new episode
