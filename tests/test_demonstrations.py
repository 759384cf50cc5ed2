"""Demonstrations in the replay buffer (sb3_hcmix.demonstrations) and HCMIX-DDPG's behaviour-cloning term."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, PPO, TD3
from stable_baselines3.common.vec_env import DummyVecEnv

from env import AeBSConfig, MultiAeBSJointEnv
from sb3_hcmix import HCMIXDDPG, VDNDDPG
from sb3_hcmix.demonstrations import copy_transitions, fill_replay_buffer

TINY = AeBSConfig(n_aebs=3, n_ues=30, max_steps=20)
FAST = dict(learning_starts=10, batch_size=16, buffer_size=2_000, policy_kwargs=dict(net_arch=[16, 16]), seed=0)


def make_vec_env(n: int = 1) -> DummyVecEnv:
    return DummyVecEnv([lambda: MultiAeBSJointEnv(TINY) for _ in range(n)])


def constant_policy(value: float):
    def policy(obs: np.ndarray) -> np.ndarray:
        return np.full((obs.shape[0], 2 * TINY.n_aebs), value)

    return policy


@pytest.mark.parametrize("n_envs", [1, 2])
def test_fill_puts_exactly_the_policys_transitions_in_the_buffer(n_envs: int) -> None:
    model = VDNDDPG("MlpPolicy", make_vec_env(n_envs), **FAST)
    reference = make_vec_env(n_envs)
    reference.seed(0)
    seen: list[np.ndarray] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        seen.append(obs.copy())
        return np.tile(np.linspace(-0.5, 0.5, 2 * TINY.n_aebs), (obs.shape[0], 1))

    model.env.seed(0)
    stored = fill_replay_buffer(model, policy, 45)
    buffer = model.replay_buffer
    n_vector = -(-45 // n_envs)
    assert stored == n_vector * n_envs and buffer.pos == n_vector and model.num_timesteps == 0
    assert buffer.observations.dtype == np.float32 and buffer.actions.dtype == np.float32
    assert buffer.actions.shape[1:] == (n_envs, 2 * TINY.n_aebs)
    np.testing.assert_array_equal(buffer.observations[:n_vector], np.stack(seen))
    expected = np.tile(np.linspace(-0.5, 0.5, 2 * TINY.n_aebs), (n_vector, n_envs, 1)).astype(np.float32)
    np.testing.assert_array_equal(buffer.actions[:n_vector], expected)
    # the same steps replayed by hand give the same rewards, next observations and flags
    obs = reference.reset()
    for t in range(n_vector):
        np.testing.assert_allclose(buffer.observations[t], obs)
        obs, rewards, dones, infos = reference.step(policy(obs))
        np.testing.assert_allclose(buffer.rewards[t], rewards, rtol=1e-6)
        np.testing.assert_array_equal(buffer.dones[t], dones.astype(np.float32))
        for i in range(n_envs):
            expected_next = infos[i]["terminal_observation"] if dones[i] else obs[i]
            np.testing.assert_allclose(buffer.next_observations[t, i], expected_next)
            assert buffer.timeouts[t, i] == infos[i].get("TimeLimit.truncated", False)
    # a 20-step episode ends at step 20 on the time limit: done and truncated (so the TD target bootstraps)
    assert buffer.dones[19].all() and buffer.timeouts[19].all() and not buffer.dones[:19].any()


def test_fill_works_for_any_off_policy_model_and_scales_the_actions() -> None:
    env = DummyVecEnv([lambda: gym.make("Pendulum-v1")])  # actions in [-2, 2]
    model = TD3("MlpPolicy", env, learning_starts=5, seed=0)
    fill_replay_buffer(model, lambda obs: np.full((1, 1), 1.0), 12)
    np.testing.assert_allclose(model.replay_buffer.actions[:12], 0.5)  # 1.0 of [-2, 2] is 0.5 in [-1, 1]
    model.learn(20)  # and it trains on


@pytest.mark.parametrize(("policy", "n_steps", "error", "match"), [
    (constant_policy(0.0), 0, ValueError, "n_steps"),
    (constant_policy(0.0), 2.5, ValueError, "n_steps"),
    ("kmeans", 10, TypeError, "policy must be a callable"),
    (lambda obs: np.zeros((1, 5)), 10, ValueError, r"shape \(1, 6\)"),
    (constant_policy(np.nan), 10, ValueError, "non-finite"),
    (constant_policy(1.5), 10, ValueError, "outside the action space"),
])
def test_bad_demonstration_input_is_a_clear_error(policy, n_steps, error, match) -> None:
    model = VDNDDPG("MlpPolicy", make_vec_env(), **FAST)
    with pytest.raises(error, match=match):
        fill_replay_buffer(model, policy, n_steps)


def test_fill_refuses_models_it_cannot_fill() -> None:
    with pytest.raises(TypeError, match="off-policy"):
        fill_replay_buffer(PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=64), constant_policy(0.0), 5)
    saved = VDNDDPG("MlpPolicy", make_vec_env(), **FAST)
    saved.env = None
    with pytest.raises(ValueError, match="no env"):
        fill_replay_buffer(saved, constant_policy(0.0), 5)


def test_copy_transitions_keeps_order_and_flags_of_a_wrapped_buffer() -> None:
    model = DDPG("MlpPolicy", make_vec_env(), buffer_size=30, learning_starts=5, seed=0)
    fill_replay_buffer(model, constant_policy(0.2), 45)  # wraps: the 30 newest remain, oldest at pos 15
    source = model.replay_buffer
    assert source.full and source.pos == 15
    target = DDPG("MlpPolicy", make_vec_env(), buffer_size=100, learning_starts=5, seed=0).replay_buffer
    assert copy_transitions(source, target) == 30
    order = [(15 + k) % 30 for k in range(30)]
    np.testing.assert_array_equal(target.observations[:30], source.observations[order])
    np.testing.assert_array_equal(target.dones[:30], source.dones[order])
    np.testing.assert_array_equal(target.timeouts[:30], source.timeouts[order])


def test_add_demonstrations_fills_both_buffers_and_a_second_call_adds() -> None:
    model = HCMIXDDPG("MlpPolicy", make_vec_env(2), **FAST)
    assert model.add_demonstrations(constant_policy(0.3), 40) == 40
    assert model.demo_buffer.size() == 20 and model.replay_buffer.pos == 20
    np.testing.assert_allclose(model.demo_buffer.actions[:20], 0.3, rtol=1e-6)
    assert model.add_demonstrations(constant_policy(-0.3), 10) == 10
    assert model.demo_buffer.size() == 25 and model.replay_buffer.pos == 25
    np.testing.assert_allclose(model.demo_buffer.actions[:20], 0.3, rtol=1e-6)
    np.testing.assert_allclose(model.demo_buffer.actions[20:25], -0.3, rtol=1e-6)
    model.learn(40)  # n_envs > 1 trains with the demonstrations
    assert model.num_timesteps == 40


def test_behaviour_cloning_is_zero_when_off_and_pulls_the_actors_when_on(tmp_path) -> None:
    def trained(bc_coef, with_demos: bool) -> HCMIXDDPG:
        model = HCMIXDDPG("MlpPolicy", make_vec_env(), bc_coef=bc_coef, **FAST)
        model.learn(30)  # past learning_starts, the buffer holds the model's own transitions
        if with_demos:
            model.add_demonstrations(constant_policy(0.8), 40)
        th.manual_seed(1)
        model.train(gradient_steps=30, batch_size=16)
        return model

    off, no_demos = trained(0.0, True), trained(0.0, False)
    # switched off, no behaviour-cloning loss is computed (the demonstrations only feed the critic)
    assert "train/bc_loss" not in off.logger.name_to_value
    on = trained(10.0, True)
    assert on.logger.name_to_value["train/bc_loss"] > 0
    obs = th.as_tensor(on.demo_buffer.observations[:20, 0])
    gap = lambda m: float((m.actor(obs).detach() - 0.8).abs().mean())  # noqa: E731
    assert gap(on) < gap(off)
    assert no_demos.demo_buffer is None
    # and the setting round-trips
    scheduled = HCMIXDDPG("MlpPolicy", make_vec_env(), bc_coef="lin_0.5", bc_q_filter=False, **FAST)
    scheduled._current_progress_remaining = 0.5
    assert scheduled.bc_weight() == pytest.approx(0.25)
    scheduled.save(tmp_path / "m")
    loaded = HCMIXDDPG.load(tmp_path / "m", env=make_vec_env())
    assert loaded.bc_coef == "lin_0.5" and loaded.bc_q_filter is False and loaded.demo_buffer is None
    loaded._current_progress_remaining = 0.5
    assert loaded.bc_weight() == pytest.approx(0.25)


def test_the_q_filter_drops_demonstrated_actions_the_critic_values_less() -> None:
    model = HCMIXDDPG("MlpPolicy", make_vec_env(), bc_coef=1.0, **FAST)
    model.add_demonstrations(constant_policy(0.8), 20)
    model.critic.q_tot = lambda obs, actions, frozen_mixer=False: -(actions - 0.8).abs().sum(1, keepdim=True)
    assert float(model.behaviour_cloning_loss(16).detach()) > 0  # the demonstrated action is the critic's best: cloned
    model.critic.q_tot = lambda obs, actions, frozen_mixer=False: -(actions + 0.8).abs().sum(1, keepdim=True)
    assert float(model.behaviour_cloning_loss(16).detach()) == 0.0  # the critic prefers the actors' action: nothing cloned


def test_bc_normalize_q_makes_the_actors_q_term_scale_free_and_round_trips(tmp_path) -> None:
    """TD3+BC's normalisation: the Q term's gradient is that of Q / mean|Q|, the same for Q and 100 Q."""
    plain = HCMIXDDPG("MlpPolicy", make_vec_env(), **FAST)
    model = HCMIXDDPG("MlpPolicy", make_vec_env(), bc_normalize_q=True, bc_coef=0.4, **FAST)
    assert plain.bc_normalize_q is False  # off by default
    q = th.tensor([[1.0], [-3.0], [2.0]], requires_grad=True)
    assert float(plain.actor_q_loss(q)) == pytest.approx(0.0)  # -mean
    grads = []
    for scale in (1.0, 100.0):
        leaf = th.tensor([[1.0], [-3.0], [2.0]], requires_grad=True)
        model.actor_q_loss(scale * leaf).backward()
        grads.append(leaf.grad.clone())
    th.testing.assert_close(grads[0], grads[1])
    th.testing.assert_close(grads[0], th.full((3, 1), -1.0 / 3.0 / 2.0))  # mean |q| = 2
    model.add_demonstrations(constant_policy(0.8), 20)
    model.learn(40)
    model.save(tmp_path / "m")
    assert HCMIXDDPG.load(tmp_path / "m", env=make_vec_env()).bc_normalize_q is True
    with pytest.raises(TypeError, match="bc_normalize_q must be a bool"):
        HCMIXDDPG("MlpPolicy", make_vec_env(), bc_normalize_q=1, **FAST)


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"bc_coef": -1.0}, ValueError, "bc_coef"),
    ({"bc_coef": float("inf")}, ValueError, "bc_coef"),
    ({"bc_coef": "lin_x"}, ValueError, "bc_coef"),
    ({"bc_coef": "0.5"}, ValueError, "bc_coef"),
    ({"bc_coef": True}, ValueError, "bc_coef"),
    ({"bc_q_filter": "yes"}, TypeError, "bc_q_filter"),
])
def test_behaviour_cloning_settings_are_validated(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        HCMIXDDPG("MlpPolicy", make_vec_env(), **FAST, **kwargs)


# ---------------------------------------------------------------------------------------------- the AeBS side
def test_energy_aware_vec_policy_flies_every_copy_towards_its_sites() -> None:
    from env import references as refs
    from env.evaluation import energy_aware_vec_policy
    from env.vec_env import make_aebs_vec_env

    venv = make_aebs_vec_env(TINY, n_envs=3, seed=0)
    obs = venv.reset()
    policy = energy_aware_vec_policy(venv, "kmeans", seed=0)
    sites = [refs.kmeans_layout(ue, TINY, np.random.default_rng(0)) for ue in venv.get_attr("ue_xy")]

    def distance_to_sites() -> np.ndarray:  # (copies,) mean distance of the AeBSs to their nearest site
        return np.array([np.linalg.norm(a[:, None] - s[None], axis=-1).min(1).mean()
                         for a, s in zip(venv.get_attr("aebs_xy"), sites)])

    start = distance_to_sites()
    for _ in range(TINY.max_steps - 1):
        actions = policy(obs)
        assert actions.shape == (3, 2 * TINY.n_aebs) and np.abs(actions).max() <= 1.0
        obs, *_ = venv.step(actions)
    assert (distance_to_sites() < 0.5 * start).all()


@pytest.mark.parametrize("batched", [True, False])
def test_energy_aware_vec_policy_flies_to_the_hinted_sites_when_the_env_shows_them(batched: bool) -> None:
    """With site_hint="kmeans_snapped" the teacher flies each AeBS to the site its observation points to, on either
    vectorized env (its own k-means could settle in another optimum)."""
    from env.evaluation import energy_aware_vec_policy
    from env.vec_env import make_aebs_vec_env

    config = TINY.replace(site_hint="kmeans_snapped", resample_ues=True, max_steps=170)  # 18 m/s across 2 km
    venv = (make_aebs_vec_env(config, n_envs=2, seed=0) if batched
            else DummyVecEnv([lambda: MultiAeBSJointEnv(config) for _ in range(2)]))
    venv.seed(0)
    obs = venv.reset()
    hinted = venv.get_attr("site_xy")
    policy = energy_aware_vec_policy(venv, "kmeans_snapped", seed=123)
    for _ in range(config.max_steps - 1):
        obs, *_ = venv.step(policy(obs))
    for aebs_xy, site_xy in zip(venv.get_attr("aebs_xy"), hinted, strict=True):
        np.testing.assert_allclose(aebs_xy, site_xy, atol=1e-6)
    assert make_aebs_vec_env(TINY, n_envs=2).get_attr("site_xy") == [None, None]  # no hint, no sites


def test_energy_aware_vec_policy_refuses_bad_input() -> None:
    from env.evaluation import energy_aware_vec_policy
    from env.vec_env import make_aebs_vec_env

    with pytest.raises(ValueError, match="sites must be one of"):
        energy_aware_vec_policy(make_aebs_vec_env(TINY), "optimized")
    with pytest.raises(ValueError, match="AeBS env"):
        energy_aware_vec_policy(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))


def test_build_model_fills_the_demonstrations_of_its_hyperparameters() -> None:
    from experiments.algorithms import build_model, check_hyperparams

    model = build_model("vdn", TINY, {"demonstration_steps": 60, "bc_coef": 0.1, "learning_starts": 10}, seed=0,
                        n_envs=2)
    assert model.replay_buffer.pos == 30 and model.demo_buffer.size() == 30 and model.num_timesteps == 0
    assert model.bc_coef == 0.1
    model.learn(40)
    for algo, hp, match in (("td3", {"demonstration_steps": 10}, "apply to"),
                            ("iddpg", {"demonstration_steps": 10}, "apply to"),
                            ("ippo", {"demonstration_sites": "kmeans"}, "apply to"),
                            ("vdn", {"demonstration_steps": -5}, "demonstration_steps=-5"),
                            ("vdn", {"demonstration_steps": 10, "demonstration_sites": "grid"},
                             "demonstration_sites='grid'")):
        with pytest.raises(ValueError, match=match):
            check_hyperparams(algo, TINY, hp)
