"""The batched VecEnv of the AeBS simulation (issue 9): exactly the transitions of n independent joint envs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from env import AeBSConfig, MultiAeBSJointEnv
from env.sampling import sample_ues
from env.vec_env import AeBSVecEnv

CONFIGS = {
    "local": AeBSConfig(n_aebs=4, n_ues=30, max_steps=6),
    "paper+bits+resampled": AeBSConfig(n_aebs=3, n_ues=20, max_steps=5, obs_mode="paper", obs_visibility_bits=True,
                                       resample_ues=True),
    "hotspots resampled": AeBSConfig(n_aebs=4, n_ues=40, max_steps=4, ue_distribution="hotspots", resample_ues=True,
                                     sensing_range_m=400.0),
    "site hint": AeBSConfig(n_aebs=4, n_ues=30, max_steps=6, site_hint="kmeans_snapped"),
    "site hint resampled": AeBSConfig(n_aebs=4, n_ues=30, max_steps=5, site_hint="kmeans_snapped", resample_ues=True),
    "best site hint resampled": AeBSConfig(n_aebs=4, n_ues=30, max_steps=5, site_hint="kmeans_snapped_best",
                                           resample_ues=True),
    "hint residual resampled": AeBSConfig(n_aebs=4, n_ues=30, max_steps=5, site_hint="kmeans_snapped",
                                          resample_ues=True, hint_residual_m=30.0),
    "hint snapped to UEs resampled": AeBSConfig(n_aebs=4, n_ues=30, max_steps=5, site_hint="kmeans_snapped",
                                                resample_ues=True, hint_residual_m=300.0, hint_snap_to_ue=True),
    "hint baseline resampled qos": AeBSConfig(n_aebs=4, n_ues=30, max_steps=5, site_hint="kmeans_snapped_best",
                                              resample_ues=True, hint_residual_m=30.0, reward_baseline="hint",
                                              objective="ee_qos"),
    # crowded: collisions (C4 reverts) and boundary clipping happen every few steps
    "collisions": AeBSConfig(n_aebs=6, n_ues=25, max_steps=7, area_m=600.0, min_separation_m=100.0,
                             boundary_penalty=0.5, dt_s=2.0, pc_mode="per_bs", idle_aebs_transmit=False),
}


def _assert_same_info(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key])
            assert a[key].dtype == b[key].dtype
        else:
            assert a[key] == b[key] and type(a[key]) is type(b[key]), (key, a[key], b[key])


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("n_envs", [1, 3])
def test_same_transitions_as_independent_joint_envs(name, n_envs) -> None:
    cfg = CONFIGS[name]
    batched = AeBSVecEnv(cfg, n_envs)
    dummy = DummyVecEnv([lambda: MultiAeBSJointEnv(cfg) for _ in range(n_envs)])
    assert batched.observation_space == dummy.observation_space and batched.action_space == dummy.action_space
    for venv in (batched, dummy):
        venv.seed(7)
    obs_b, obs_d = batched.reset(), dummy.reset()
    np.testing.assert_array_equal(obs_b, obs_d)
    assert obs_b.dtype == obs_d.dtype == np.float32
    for a, b in zip(batched.reset_infos, dummy.reset_infos, strict=True):
        _assert_same_info(a, b)
    rng = np.random.default_rng(0)
    collisions = 0
    for _ in range(3 * cfg.max_steps + 2):  # across auto-resets
        actions = rng.uniform(-1.3, 1.3, size=(n_envs, 2 * cfg.n_aebs)).astype(np.float32)  # clipped by both
        out_b, out_d = batched.step(actions), dummy.step(actions)
        np.testing.assert_array_equal(out_b[0], out_d[0])
        np.testing.assert_array_equal(out_b[1], out_d[1])
        assert out_b[1].dtype == out_d[1].dtype
        np.testing.assert_array_equal(out_b[2], out_d[2])
        for a, b in zip(out_b[3], out_d[3], strict=True):
            _assert_same_info(a, b)
            collisions += a["collisions"]
        for a, b in zip(batched.reset_infos, dummy.reset_infos, strict=True):
            _assert_same_info(a, b)
        np.testing.assert_array_equal(batched.get_attr("aebs_xy"), dummy.get_attr("aebs_xy"))
        np.testing.assert_array_equal(batched.get_attr("ue_xy"), dummy.get_attr("ue_xy"))
    if name == "collisions":
        assert collisions > 0  # the C4 path ran


def test_reset_options_and_unseeded_copies_match_the_joint_env() -> None:
    cfg = CONFIGS["local"]
    given = sample_ues(cfg.replace(ue_distribution="hotspots"), np.random.default_rng(3))
    batched = AeBSVecEnv(cfg, 2)
    dummy = DummyVecEnv([lambda: MultiAeBSJointEnv(cfg) for _ in range(2)])
    for venv in (batched, dummy):
        venv.seed(0)
        venv.set_options([{"ue_xy": given}, {}])
    np.testing.assert_array_equal(batched.reset(), dummy.reset())
    np.testing.assert_array_equal(batched.get_attr("ue_xy", 0)[0], given)
    # the given layout holds for that episode only; the auto-reset goes back to the fixed layout
    zero = np.zeros((2, 2 * cfg.n_aebs), dtype=np.float32)
    for _ in range(cfg.max_steps):
        out_b, out_d = batched.step(zero), dummy.step(zero)
        np.testing.assert_array_equal(out_b[0], out_d[0])
    np.testing.assert_array_equal(batched.get_attr("ue_xy", 0)[0], dummy.get_attr("ue_xy", 1)[0])
    # never seeded: the copies differ from each other (OS entropy), as unseeded joint envs do
    fresh = AeBSVecEnv(cfg, 2)
    obs = fresh.reset()
    assert not np.array_equal(obs[0], obs[1])


def test_bad_input_is_refused_clearly() -> None:
    cfg = CONFIGS["local"]
    venv = AeBSVecEnv(cfg, 2)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step(np.zeros((2, 8)))
    venv.seed(0)
    venv.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 8\) \(n_envs, 2 \* n_aebs\), got \(8,\)"):
        venv.step(np.zeros(8))
    bad = np.zeros((2, 8))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="actions must be finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="complex"):
        venv.step(np.zeros((2, 8), dtype=complex))
    venv.set_options({"ue_xy": np.zeros((3, 2))})
    with pytest.raises(ValueError, match=r'options\["ue_xy"\] must have shape \(30, 2\)'):
        venv.reset()
    with pytest.raises(ValueError, match="n_envs must be an int >= 1, got 0"):
        AeBSVecEnv(cfg, 0)
    with pytest.raises(TypeError, match="config must be an AeBSConfig"):
        AeBSVecEnv({"n_aebs": 3}, 1)
    with pytest.raises(AttributeError, match="no per-copy attribute 'state'"):
        venv.get_attr("state")
    with pytest.raises(AttributeError, match="cannot call 'render'"):
        venv.env_method("render")
    with pytest.raises(IndexError, match=r"indices \[2\] out of range"):
        venv.get_attr("aebs_xy", 2)
    assert venv.get_attr("joint_layout", [0, 1]) == [MultiAeBSJointEnv(cfg).joint_layout] * 2
    assert venv.env_is_wrapped(object) == [False, False]


def test_training_on_it_is_training_on_the_joint_envs() -> None:
    """build_model's env: the same model, bit for bit, as SB3's make_vec_env of MultiAeBSJointEnv (n = 1 and 2)."""
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    from env.vec_env import make_aebs_vec_env
    from sb3_hcmix import HCMIXDDPG

    cfg = AeBSConfig(n_aebs=3, n_ues=20, max_steps=8)
    for n in (1, 2):
        params = []
        for venv in (make_vec_env(MultiAeBSJointEnv, n_envs=n, seed=3, env_kwargs={"config": cfg}),
                     make_aebs_vec_env(cfg, n, seed=3)):
            model = HCMIXDDPG("MlpPolicy", venv, learning_starts=30, batch_size=16, seed=3, device="cpu",
                              policy_kwargs={"net_arch": [16]})
            model.learn(80)
            assert model._n_updates > 0
            params.append(th.cat([p.detach().flatten() for p in model.policy.parameters()]))
        assert th.equal(params[0], params[1])


@pytest.mark.parametrize("name", ["local", "hint residual resampled", "hint baseline resampled qos", "collisions"])
def test_simulate_actions_is_the_step_it_simulates_and_changes_nothing(name) -> None:
    """simulate_actions: action k from every copy's state gives what step() would (bit for bit, before the
    auto-reset), and the env then steps exactly as a twin that was never asked."""
    cfg = CONFIGS[name]
    queried, twin = AeBSVecEnv(cfg, 3), AeBSVecEnv(cfg, 3)
    queried.seed(11), twin.seed(11)
    queried.reset(), twin.reset()
    rng = np.random.default_rng(0)
    dim = 2 * cfg.n_aebs
    for _ in range(3 * cfg.max_steps):
        taken = rng.uniform(-1.0, 1.0, (3, dim))
        candidates = rng.uniform(-1.3, 1.3, (3, 4, dim))  # out of range is clipped, as step clips
        candidates[:, 2] = taken
        next_obs, rewards, terminated = queried.simulate_actions(candidates)
        branch_obs, branch_rewards, _, _ = copy.deepcopy(queried).step(candidates[:, 0])
        assert next_obs.shape == (3, 4, queried.observation_space.shape[0]) and next_obs.dtype == np.float32
        assert rewards.shape == (3, 4) and rewards.dtype == np.float32 and not terminated.any()
        obs, step_rewards, dones, infos = queried.step(taken)
        twin_obs, twin_rewards, _, twin_infos = twin.step(taken)
        np.testing.assert_array_equal(obs, twin_obs)
        np.testing.assert_array_equal(step_rewards, twin_rewards)
        for info, twin_info in zip(infos, twin_infos, strict=True):
            _assert_same_info(info, twin_info)
        np.testing.assert_array_equal(rewards[:, 2], step_rewards)
        for c in range(3):
            np.testing.assert_array_equal(next_obs[c, 2], infos[c]["terminal_observation"] if dones[c] else obs[c])
        # another candidate is what a deep copy of the env, taken before the step, does when stepped with it
        for c in range(3):
            if not dones[c]:
                np.testing.assert_array_equal(next_obs[c, 0], branch_obs[c])
        np.testing.assert_array_equal(rewards[:, 0], branch_rewards)
        assert not np.array_equal(rewards[:, 0], rewards[:, 2])


def test_simulate_actions_refuses_bad_input_clearly() -> None:
    venv = AeBSVecEnv(CONFIGS["local"], 2)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.simulate_actions(np.zeros((2, 1, 8)))
    venv.seed(0)
    venv.reset()
    for shape in [(2, 8), (3, 1, 8), (2, 1, 6), (2, 0, 8)]:
        with pytest.raises(ValueError, match=r"actions must have shape \(2, k, 8\) \(n_envs, k >= 1, 2 \* n_aebs\)"):
            venv.simulate_actions(np.zeros(shape))
    bad = np.zeros((2, 3, 8))
    bad[1, 2, 5] = np.inf
    with pytest.raises(ValueError, match="actions must be finite"):
        venv.simulate_actions(bad)
