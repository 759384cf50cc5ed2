"""HCMIX/QMIX/VDN-DDPG on the multi-AeBS joint env: training, SB3 integration, save/load, export, errors, learning."""

from __future__ import annotations

import glob
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from env import AeBSConfig, MultiAeBSJointEnv
from env import references as refs
from env.physics import evaluate_deployment
from experiments.training import aebs_info_logger
from sb3_hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG, JointLayout, get_preset, set_torch_threads
from sb3_hcmix.hcmix import HCMIXPolicy
from sb3_hcmix.hcmix.export import agent_actor, export_actor
from sb3_hcmix.mixers import HGCNMixer, QMixer, VDNMixer
from sb3_hcmix.presets import PRESETS
from sb3_hcmix.utils import TORCH_THREADS_ENV_VAR, resolve_torch_threads

TINY = AeBSConfig(n_aebs=3, n_ues=30, max_steps=20)
FAST = dict(learning_starts=50, batch_size=32, buffer_size=2_000, policy_kwargs=dict(net_arch=[16, 16]))
MIXER_CLASSES = {"hgcn": HGCNMixer, "qmix": QMixer, "vdn": VDNMixer}


def make_env(config: AeBSConfig = TINY) -> MultiAeBSJointEnv:
    return MultiAeBSJointEnv(config)


def make_vec_env(n_envs: int, config: AeBSConfig = TINY) -> DummyVecEnv:
    return DummyVecEnv([lambda: Monitor(make_env(config)) for _ in range(n_envs)])


def fast_model(cls=HCMIXDDPG, env=None, **kwargs) -> HCMIXDDPG:
    params = {**FAST, **kwargs}
    params["policy_kwargs"] = {**FAST["policy_kwargs"], **kwargs.get("policy_kwargs", {})}
    return cls("MlpPolicy", make_env() if env is None else env, seed=0, **params)


def joint_obs(n: int = 8, seed: int = 0) -> np.ndarray:
    env = make_env()
    obs = []
    for i in range(n):
        o, _ = env.reset(seed=seed + i)
        o, *_ = env.step(env.action_space.sample())
        obs.append(o)
    return np.stack(obs)


def state_dicts_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        _assert_nested_equal(a[key], b[key], key)


def _assert_nested_equal(x, y, where: str) -> None:
    if isinstance(x, th.Tensor):
        assert isinstance(y, th.Tensor) and th.equal(x, y), where
    elif isinstance(x, dict):
        assert x.keys() == y.keys(), where
        for k in x:
            _assert_nested_equal(x[k], y[k], f"{where}.{k}")
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y), where
        for i, (u, v) in enumerate(zip(x, y)):
            _assert_nested_equal(u, v, f"{where}[{i}]")
    else:
        assert x == y, where


# ---------------------------------------------------------------------------------------------- fake envs
class NoLayoutEnv(gym.Env):
    """A Box env without ``joint_layout`` (a plain single-agent env)."""

    observation_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        return np.zeros(4, np.float32), 0.0, False, False, {}


class DiscreteJointEnv(NoLayoutEnv):
    """Announces a joint layout but has a discrete action space."""

    joint_layout = JointLayout(n_agents=1, agent_obs_dim=2, agent_action_dim=2, state_dim=2)
    action_space = spaces.Discrete(3)


class WrongLayoutEnv(NoLayoutEnv):
    """Announces a layout that does not match its spaces."""

    joint_layout = JointLayout(n_agents=2, agent_obs_dim=2, agent_action_dim=2, state_dim=2)


# ---------------------------------------------------------------------------------------------- construction
def test_layout_comes_from_env_and_is_stored_in_policy_kwargs() -> None:
    env = make_env()
    model = fast_model(env=env)
    assert model.joint_layout == JointLayout.from_dict(env.joint_layout)
    assert model.policy_kwargs["joint_layout"] == env.joint_layout
    assert model.policy_kwargs["mixer"] == "hgcn"
    assert isinstance(model.policy, HCMIXPolicy)
    # the mixer is inside the critic: trained by the critic optimizer, covered by the critic target
    assert model.mixer is model.critic.mixer and model.mixer_target is model.critic_target.mixer
    optimised = {id(p) for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in optimised for p in model.mixer.parameters())
    assert len(list(model.mixer.parameters())) > 0
    # DDPG: one critic, time-limit truncations bootstrap
    assert model.policy.n_critics == 1
    assert model.replay_buffer.handle_timeout_termination


@pytest.mark.parametrize("cls, mixer", [(HCMIXDDPG, "hgcn"), (QMIXDDPG, "qmix"), (VDNDDPG, "vdn")])
def test_default_mixer_of_each_class(cls, mixer: str) -> None:
    model = fast_model(cls)
    assert isinstance(model.mixer, MIXER_CLASSES[mixer])
    assert model.policy_kwargs["mixer"] == mixer


def test_mixer_argument_and_policy_kwargs() -> None:
    assert isinstance(fast_model(mixer="vdn").mixer, VDNMixer)
    assert isinstance(fast_model(policy_kwargs=dict(mixer="qmix")).mixer, QMixer)
    with pytest.raises(ValueError, match="conflicts"):
        fast_model(mixer="vdn", policy_kwargs=dict(mixer="qmix"))


def test_policy_options_build_the_requested_networks() -> None:
    model = fast_model(
        policy_kwargs=dict(
            share_actor_params=False,
            share_critic_params=False,
            net_arch=dict(pi=[8], qf=[12, 12]),
        ),
        mixer_kwargs=dict(self_loops=True, n_edges=8, embed_dim=16, hypernet_embed=24),  # the mixer's sizes
    )
    n = TINY.n_aebs
    first_actor = model.actor.mu.net[0]
    assert first_actor.weight.shape == (n, TINY.agent_obs_dim, 8)  # (n_agents, in, out): batched, separate weights
    assert model.critic.q_net.net[0].weight.shape == (n, TINY.agent_obs_dim + 2, 12)
    assert model.mixer.edge_weight_1.shape == (8 + n,)
    assert model.mixer.qmix.embed_dim == 16 and model.mixer.qmix.hypernet_embed == 24
    shared = fast_model()
    assert shared.actor.mu.agent_bias.shape == (n, 16)  # agent id of the shared actor
    assert shared.critic.q_net.agent_bias is None  # FACMAC: no agent id in the shared critic
    assert fast_model(policy_kwargs=dict(critic_agent_id=True)).critic.q_net.agent_bias.shape == (n, 16)


def test_shared_actor_agent_id_equals_one_hot_input() -> None:
    """The per-agent first-layer bias is exactly a linear layer over [o_i, onehot(i)]."""
    model = fast_model()
    mu = model.actor.mu
    obs = th.as_tensor(joint_obs(4))
    agent_obs, _ = model.joint_layout.split_obs(obs)
    first = mu.net[0]
    n = TINY.n_aebs
    full = th.nn.Linear(TINY.agent_obs_dim + n, first.out_features)
    with th.no_grad():
        full.weight.copy_(th.cat([first.weight, mu.agent_bias.T], dim=1))
        full.bias.copy_(first.bias)
        onehot = th.eye(n).expand(obs.shape[0], n, n)
        expected = mu.net[1:](full(th.cat([agent_obs, onehot], dim=-1)))
        th.testing.assert_close(mu(agent_obs), expected)


def test_separate_weights_match_per_agent_loop() -> None:
    model = fast_model(policy_kwargs=dict(share_actor_params=False, share_critic_params=False))
    obs = th.as_tensor(joint_obs(5))
    agent_obs, _ = model.joint_layout.split_obs(obs)
    with th.no_grad():
        batched = model.actor.forward_preactivation(obs)
        for i in range(TINY.n_aebs):
            th.testing.assert_close(batched[:, i], model.actor.mu.agent_network(i)(agent_obs[:, i]))


def test_actor_is_decentralised() -> None:
    """Agent i's action depends on o_i only: changing the others' observations or the state leaves it unchanged."""
    for share in (True, False):
        model = fast_model(policy_kwargs=dict(share_actor_params=share))
        obs = th.as_tensor(joint_obs(6))
        layout = model.joint_layout
        with th.no_grad():
            base = layout.split_actions(model.actor(obs))
            for i in range(layout.n_agents):
                perturbed = obs.clone()
                keep = slice(i * layout.agent_obs_dim, (i + 1) * layout.agent_obs_dim)
                noise = th.rand_like(perturbed)
                noise[:, keep] = perturbed[:, keep]
                out = layout.split_actions(model.actor(noise))
                th.testing.assert_close(out[:, i], base[:, i])


# ---------------------------------------------------------------------------------------------- training
@pytest.mark.parametrize("mixer", ["hgcn", "qmix", "vdn"])
@pytest.mark.parametrize("n_envs", [1, 2])
def test_trains_every_mixer(mixer: str, n_envs: int) -> None:
    model = fast_model(env=make_vec_env(n_envs), mixer=mixer)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(160)
    assert model.num_timesteps >= 160
    assert model._n_updates > 0
    after = list(model.policy.parameters())
    assert any(not th.equal(b, a) for b, a in zip(before, after))
    assert all(th.isfinite(p).all() for p in after)
    assert model.replay_buffer.n_envs == n_envs


@pytest.mark.parametrize("mixer", ["hgcn", "qmix"])
def test_trains_with_separate_weights_and_self_loops(mixer: str) -> None:
    model = fast_model(
        mixer=mixer,
        policy_kwargs=dict(share_actor_params=False, share_critic_params=False),
        mixer_kwargs=dict(self_loops=True) if mixer == "hgcn" else None,
    )
    model.learn(120)
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


def test_train_logs_sb3_keys_and_env_metrics(tmp_path) -> None:
    model = fast_model(learning_starts=20)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(120, log_interval=1, callback=aebs_info_logger())
    import csv

    with open(tmp_path / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    keys = set(rows[-1])
    for key in ("train/actor_loss", "train/critic_loss", "train/n_updates", "rollout/ep_rew_mean"):
        assert key in keys, key
    for key in (
        "rollout/capacity_mbps",
        "rollout/power_w",
        "rollout/ee_mbit_per_j",
        "rollout/final_hover_ee_mbit_per_j",
    ):
        assert key in keys, key
        values = [float(r[key]) for r in rows if r.get(key)]
        assert values and all(np.isfinite(values)) and all(v > 0 for v in values)


def test_tensorboard_log_writes_rollout_ee(tmp_path) -> None:
    model = fast_model(tensorboard_log=str(tmp_path))
    model.learn(100, log_interval=1, callback=aebs_info_logger())
    files = glob.glob(str(tmp_path / "HCMIXDDPG_1" / "events.out.tfevents.*"))
    assert files, os.listdir(tmp_path)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(files[0])
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "rollout/ee_mbit_per_j" in tags and "train/critic_loss" in tags


def test_td_target_bootstraps_through_truncation() -> None:
    """The 20-step limit is a truncation: stored as done + timeout, sampled with done = 0."""
    model = fast_model(learning_starts=1_000)
    model.learn(TINY.max_steps * 2)
    buffer = model.replay_buffer
    last = TINY.max_steps - 1
    assert buffer.dones[last, 0] == 1 and buffer.timeouts[last, 0] == 1
    data = buffer._get_samples(np.array([last]), env=None)
    assert float(data.dones[0, 0]) == 0.0


def test_polyak_targets_cover_actor_critic_and_mixer() -> None:
    model = fast_model(tau=0.25, learning_starts=40)
    model.learn(60)
    actor_t = [p.detach().clone() for p in model.actor_target.parameters()]
    critic_t = [p.detach().clone() for p in model.critic_target.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    for old, new, online in zip(actor_t, model.actor_target.parameters(), model.actor.parameters()):
        th.testing.assert_close(new, 0.75 * old + 0.25 * online)
    for old, new, online in zip(critic_t, model.critic_target.parameters(), model.critic.parameters()):
        th.testing.assert_close(new, 0.75 * old + 0.25 * online)
    mixer_keys = [k for k in model.critic_target.state_dict() if k.startswith("mixer.")]
    assert mixer_keys


def test_gradient_reaches_every_actor_through_the_mixer() -> None:
    model = fast_model(policy_kwargs=dict(share_actor_params=False))
    model.learn(60)
    obs = th.as_tensor(joint_obs(16))
    model.actor.optimizer.zero_grad()
    loss = -model.critic.q_tot(obs, model.actor(obs)).mean()
    loss.backward()
    grad = model.actor.mu.net[0].weight.grad  # (n_agents, in, out)
    assert grad is not None
    assert all(grad[i].abs().sum() > 0 for i in range(TINY.n_aebs))


def test_same_seed_same_run() -> None:
    # one after the other: SB3's action noise draws from the global numpy RNG, which each model's seed resets
    a = fast_model(epsilon=0.2)
    a.learn(100)
    b = fast_model(epsilon=0.2)
    b.learn(100)
    for pa, pb in zip(a.policy.state_dict().values(), b.policy.state_dict().values()):
        assert th.equal(pa, pb)


# ---------------------------------------------------------------------------------------------- exploration
def test_epsilon_one_gives_uniform_actions_not_the_policy() -> None:
    model = fast_model(epsilon=1.0, action_noise_sigma=0.0, learning_starts=0)
    model._last_obs = model.env.reset()
    policy_action, _ = model.predict(model._last_obs, deterministic=True)
    actions = np.concatenate([model._sample_action(0, None, 1)[1] for _ in range(400)])
    assert np.all(np.abs(actions) <= 1.0)
    assert not np.any(np.isclose(actions, policy_action, atol=1e-7).all(axis=1))
    assert abs(actions.mean()) < 0.05 and abs(actions.std() - 1 / np.sqrt(3)) < 0.03
    # and the env action equals the stored (scaled) action for the [-1, 1] box
    env_action, buffer_action = model._sample_action(0, None, 1)
    np.testing.assert_allclose(env_action, buffer_action)


def test_epsilon_zero_without_noise_is_the_policy() -> None:
    model = fast_model(epsilon=0.0, action_noise_sigma=0.0, learning_starts=0)
    assert model.action_noise is None
    model._last_obs = model.env.reset()
    policy_action, _ = model.predict(model._last_obs, deterministic=True)
    np.testing.assert_allclose(model._sample_action(0, None, 1)[1], policy_action, atol=1e-6)


def test_epsilon_replaces_whole_agent_actions_with_probability_epsilon() -> None:
    model = fast_model(epsilon=0.3, action_noise_sigma=0.0, learning_starts=0)
    model._last_obs = model.env.reset()
    policy_action, _ = model.predict(model._last_obs, deterministic=True)
    policy_agents = policy_action.reshape(TINY.n_aebs, 2)
    replaced = []
    for _ in range(500):
        agents = model._sample_action(0, None, 1)[1].reshape(TINY.n_aebs, 2)
        same = np.isclose(agents, policy_agents, atol=1e-6)
        assert np.all(same.all(axis=1) | ~same.any(axis=1))  # an agent's action is kept or replaced as a whole
        replaced.append(~same.all(axis=1))
    assert abs(np.mean(replaced) - 0.3) < 0.05


def test_epsilon_held_for_the_episode_keeps_agents_and_actions_until_the_episode_ends() -> None:
    """epsilon_hold="episode": the same agents act with the same random actions every step of an episode (the
    policy's own actions are kept for the others); a new episode draws anew, with probability epsilon per agent."""
    with pytest.raises(ValueError, match="epsilon_hold must be one of"):
        fast_model(epsilon_hold="trajectory")
    model = fast_model(epsilon=0.4, epsilon_hold="episode", action_noise_sigma=0.0, learning_starts=0)
    env = model.env
    model._last_obs = env.reset()
    replaced = []
    for _episode in range(60):
        first = None
        for _ in range(TINY.max_steps):
            policy_action, _ = model.predict(model._last_obs, deterministic=True)
            env_action, buffer_action = model._sample_action(0, None, 1)
            agents = buffer_action.reshape(TINY.n_aebs, 2)
            random_agents = ~np.isclose(agents, policy_action.reshape(TINY.n_aebs, 2), atol=1e-6).all(axis=1)
            if first is None:
                first = (random_agents, agents[random_agents].copy())
                replaced.append(random_agents)
            else:  # held: the same agents, the same actions
                np.testing.assert_array_equal(random_agents, first[0])
                np.testing.assert_array_equal(agents[random_agents], first[1])
            new_obs, rewards, dones, infos = env.step(env_action)
            model._store_transition(model.replay_buffer, buffer_action, new_obs, rewards, dones, infos)
        assert dones.all()  # the episode's last step
    assert abs(np.mean(replaced) - 0.4) < 0.08
    assert len({tuple(mask) for mask in replaced}) > 1  # episodes drew anew which agents act randomly


def test_epsilon_held_per_env_redraws_only_the_envs_whose_episode_ended() -> None:
    model = fast_model(env=make_vec_env(2), epsilon=0.5, epsilon_hold="episode", action_noise_sigma=0.0,
                       learning_starts=0)
    model._last_obs = model.env.reset()
    shape = (2, TINY.n_aebs, 2)
    mask, actions = (a.copy() for a in model._held_epsilon_now(shape))
    for _ in range(20):  # no episode ended: held in both envs
        model._redraw_held_epsilon(np.array([False, False]))
        now = model._held_epsilon_now(shape)
        np.testing.assert_array_equal(now[0], mask)
        np.testing.assert_array_equal(now[1], actions)
    model._redraw_held_epsilon(np.array([True, False]))  # env 0's episode ended
    now = model._held_epsilon_now(shape)
    np.testing.assert_array_equal(now[0][1], mask[1])
    np.testing.assert_array_equal(now[1][1], actions[1])
    assert not np.array_equal(now[1][0], actions[0])
    env_action, buffer_action = model._sample_action(0, None, 2)  # and it acts on both envs
    assert buffer_action.shape == (2, TINY.n_aebs * 2)


def test_warmup_is_uniform_and_noise_is_gaussian_by_default() -> None:
    model = fast_model()
    assert isinstance(model.action_noise, NormalActionNoise)
    custom = fast_model(action_noise=NormalActionNoise(np.zeros(6), 0.3 * np.ones(6)))
    assert np.allclose(custom.action_noise._sigma, 0.3)


# ---------------------------------------------------------------------------------------------- save / load
@pytest.mark.parametrize("mixer, share", [("hgcn", True), ("qmix", False), ("vdn", True)])
def test_save_load_round_trip_is_exact(tmp_path, mixer: str, share: bool) -> None:
    model = fast_model(mixer=mixer, policy_kwargs=dict(share_actor_params=share),
                       mixer_kwargs=dict(self_loops=True) if mixer == "hgcn" and share else None)
    model.learn(120)
    path, buffer_path = tmp_path / "model.zip", tmp_path / "buffer.pkl"
    model.save(path)
    model.save_replay_buffer(buffer_path)

    loaded = type(model).load(path, env=make_env())
    loaded.load_replay_buffer(buffer_path)
    # every parameter: online, targets, mixer (inside the critics)
    state_dicts_equal(model.policy.state_dict(), loaded.policy.state_dict())
    assert any(k.startswith("critic_target.mixer.") for k in loaded.policy.state_dict()) or mixer == "vdn"
    # optimizer states (Adam moments and step counts)
    state_dicts_equal(model.actor.optimizer.state_dict(), loaded.actor.optimizer.state_dict())
    state_dicts_equal(model.critic.optimizer.state_dict(), loaded.critic.optimizer.state_dict())
    assert len(loaded.critic.optimizer.state) == len(list(loaded.critic.parameters()))
    # replay buffer
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(model.replay_buffer, name), getattr(loaded.replay_buffer, name))
    assert loaded.replay_buffer.pos == model.replay_buffer.pos
    # same algorithm settings
    assert loaded.policy_kwargs == model.policy_kwargs and loaded.epsilon == model.epsilon
    assert loaded._n_updates == model._n_updates and loaded.num_timesteps == model.num_timesteps
    # predictions
    obs = joint_obs(8)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    # training continues
    n_updates = loaded._n_updates
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded._n_updates > n_updates and loaded.num_timesteps >= model.num_timesteps + 60


def test_load_without_env_and_set_parameters(tmp_path) -> None:
    model = fast_model(mixer="hgcn")
    model.learn(80)
    model.save(tmp_path / "m")
    bare = HCMIXDDPG.load(tmp_path / "m")  # no env: the layout comes from policy_kwargs
    obs = joint_obs(4)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], bare.predict(obs, deterministic=True)[0])
    fresh = fast_model(mixer="hgcn")
    fresh.set_parameters(str(tmp_path / "m.zip"))
    state_dicts_equal(model.policy.state_dict(), fresh.policy.state_dict())
    state_dicts_equal(model.critic.optimizer.state_dict(), fresh.critic.optimizer.state_dict())


def test_load_into_wrong_env_fails(tmp_path) -> None:
    model = fast_model()
    model.save(tmp_path / "m")
    with pytest.raises(ValueError):
        HCMIXDDPG.load(tmp_path / "m", env=make_env(AeBSConfig(n_aebs=4, n_ues=30, max_steps=20)))


def test_policy_save_load(tmp_path) -> None:
    model = fast_model()
    model.policy.save(str(tmp_path / "policy.pt"))
    policy = HCMIXPolicy.load(str(tmp_path / "policy.pt"))
    obs = joint_obs(3)
    np.testing.assert_array_equal(model.policy.predict(obs)[0], policy.predict(obs)[0])


# ---------------------------------------------------------------------------------------------- export (CTDE)
@pytest.mark.parametrize("share, method", [(True, "script"), (False, "script"), (True, "trace"), (False, "export")])
def test_exported_actor_reproduces_predict(tmp_path, share: bool, method: str) -> None:
    model = fast_model(policy_kwargs=dict(share_actor_params=share))
    model.learn(80)
    obs = joint_obs(6)
    joint_action, _ = model.predict(obs, deterministic=True)
    layout = model.joint_layout
    agent_obs, _ = layout.split_obs(obs)
    for agent in range(layout.n_agents):
        path = tmp_path / f"actor_{agent}.pt"
        model.export_actor(path, agent=agent, method=method)
        actor = th.export.load(str(path)).module() if method == "export" else th.jit.load(str(path))
        out = actor(th.as_tensor(agent_obs[:, agent])).numpy()
        np.testing.assert_allclose(out, layout.split_actions(joint_action)[:, agent], rtol=1e-5, atol=1e-6)
        single_obs = th.as_tensor(agent_obs[:1, agent]) if method == "export" else th.as_tensor(agent_obs[0, agent])
        single = actor(single_obs).numpy()
        assert single.shape[-1] == layout.agent_action_dim
        assert np.all(np.abs(single) <= 1.0)


def test_exported_actor_runs_with_torch_alone(tmp_path) -> None:
    model = fast_model()
    path = tmp_path / "actor.pt"
    export_actor(model, path, agent=1)
    obs = joint_obs(1)
    expected = model.joint_layout.split_actions(model.predict(obs, deterministic=True)[0])[0, 1]
    agent_obs = model.joint_layout.split_obs(obs)[0][0, 1]
    code = (
        "import sys, torch\n"
        f"actor = torch.jit.load({str(path)!r})\n"
        f"print(' '.join(repr(float(v)) for v in actor(torch.tensor({agent_obs.tolist()!r}))))\n"
        "assert not any(m.startswith(('stable_baselines3', 'sb3_hcmix', 'env')) for m in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    np.testing.assert_allclose([float(v) for v in out.stdout.split()], expected, rtol=1e-5, atol=1e-6)


def test_export_rejects_bad_agent(tmp_path) -> None:
    model = fast_model()
    with pytest.raises(ValueError, match="agent"):
        model.export_actor(tmp_path / "a.pt", agent=TINY.n_aebs)
    with pytest.raises(ValueError, match="method"):
        model.export_actor(tmp_path / "a.pt", agent=0, method="onnx")
    assert isinstance(agent_actor(model, 0), th.nn.Module)


# ---------------------------------------------------------------------------------------------- SB3 integration
def test_callbacks_evaluate_policy_and_progress_bar(tmp_path) -> None:
    model = fast_model()
    eval_cb = EvalCallback(
        Monitor(make_env()), n_eval_episodes=2, eval_freq=60, log_path=str(tmp_path / "eval"), verbose=0
    )
    ckpt_cb = CheckpointCallback(save_freq=60, save_path=str(tmp_path / "ckpt"), name_prefix="hcmix")
    model.learn(130, callback=[eval_cb, ckpt_cb], progress_bar=True)
    assert (tmp_path / "eval" / "evaluations.npz").exists()
    checkpoints = sorted(glob.glob(str(tmp_path / "ckpt" / "hcmix_*_steps.zip")))
    assert len(checkpoints) >= 2
    HCMIXDDPG.load(checkpoints[-1], env=make_env())
    mean, std = evaluate_policy(model, Monitor(make_env()), n_eval_episodes=2)
    assert np.isfinite(mean) and np.isfinite(std)


def test_device_cpu_and_auto() -> None:
    model = fast_model(device="cpu")
    assert model.device.type == "cpu" and next(model.policy.parameters()).device.type == "cpu"
    model.learn(60)
    auto = fast_model(device="auto")
    assert auto.device.type == ("cuda" if th.cuda.is_available() else "cpu")


def test_predict_shapes() -> None:
    model = fast_model()
    obs = joint_obs(3)
    assert model.predict(obs[0], deterministic=True)[0].shape == (2 * TINY.n_aebs,)
    actions = model.predict(obs, deterministic=True)[0]
    assert actions.shape == (3, 2 * TINY.n_aebs) and np.all(np.abs(actions) <= 1)


# ---------------------------------------------------------------------------------------------- bad input
def test_unknown_mixer_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"mixer must be one of \['hgcn', 'qmix', 'vdn'\], got 'gnn'"):
        HCMIXDDPG("MlpPolicy", make_env(), mixer="gnn")
    with pytest.raises(ValueError, match="mixer"):
        HCMIXDDPG("MlpPolicy", make_env(), policy_kwargs=dict(mixer="sum"))


def test_env_without_joint_layout_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match="needs a joint multi-agent env exposing `joint_layout`.*ParallelJointEnv"):
        HCMIXDDPG("MlpPolicy", NoLayoutEnv())
    with pytest.raises(TypeError, match="joint_layout"):
        HCMIXDDPG("MlpPolicy", gym.make("Pendulum-v1"))


def test_non_box_action_space_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match="Box action space"):
        HCMIXDDPG("MlpPolicy", DiscreteJointEnv())


def test_layout_not_matching_spaces_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="does not match joint_layout"):
        HCMIXDDPG("MlpPolicy", WrongLayoutEnv())


def test_other_bad_arguments() -> None:
    with pytest.raises(ValueError, match="n_critics"):
        fast_model(policy_kwargs=dict(n_critics=3))
    with pytest.raises(ValueError, match="epsilon"):
        fast_model(epsilon=1.5)
    with pytest.raises(TypeError, match="HCMIXPolicy"):
        from stable_baselines3.td3.policies import TD3Policy

        HCMIXDDPG(TD3Policy, make_env())


# ---------------------------------------------------------------------------------------------- TD3's options
@pytest.mark.parametrize("kwargs, name", [
    (dict(policy_kwargs=dict(n_critics=0)), "n_critics"),
    (dict(policy_kwargs=dict(n_critics=True)), "n_critics"),
    (dict(policy_kwargs=dict(n_critics=2.0)), "n_critics"),
    (dict(policy_delay=0), "policy_delay"),
    (dict(policy_delay=1.5), "policy_delay"),
    (dict(actor_learning_starts=-1), "actor_learning_starts"),
    (dict(actor_learning_starts=2.0), "actor_learning_starts"),
    (dict(actor_learning_starts=True), "actor_learning_starts"),
    (dict(target_policy_noise=-0.1), "target_policy_noise"),
    (dict(target_policy_noise=float("nan")), "target_policy_noise"),
    (dict(target_noise_clip=float("inf")), "target_noise_clip"),
    (dict(target_noise_clip="0.5"), "target_noise_clip"),
])
def test_td3_options_are_validated(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        fast_model(**kwargs)


def test_twin_critics_are_two_independent_factorisations() -> None:
    model = fast_model(policy_kwargs=dict(n_critics=2))
    critic = model.critic
    assert critic.n_critics == 2 and len(critic.twin_q_nets) == 1 and len(critic.twin_mixers) == 1
    first = {id(p) for p in [*critic.q_net.parameters(), *critic.mixer.parameters()]}
    second = [*critic.twin_q_nets[0].parameters(), *critic.twin_mixers[0].parameters()]
    assert second and not first & {id(p) for p in second}
    # the critic optimizer and the Polyak update cover the twin too
    optimised = {id(p) for group in critic.optimizer.param_groups for p in group["params"]}
    assert {id(p) for p in second} <= optimised
    obs = th.as_tensor(joint_obs(4))
    actions = model.actor(obs)
    q1, q2 = critic(obs, actions)
    assert th.equal(q1, critic.q_tot(obs, actions)) and not th.allclose(q1, q2)


def test_twin_target_is_the_smaller_q_tot_and_smoothing_perturbs_the_target_actions() -> None:
    model = fast_model(policy_kwargs=dict(n_critics=2))
    obs = th.as_tensor(joint_obs(6))
    rewards, dones = th.full((6, 1), 0.5), th.tensor([[0.0], [1.0], [0.0], [0.0], [1.0], [0.0]])
    with th.no_grad():
        model.critic_target.twin_q_nets[0].net[-1].bias.add_(-3.0)  # the twin now under-estimates
        q1, q2 = model.critic_target(obs, model.actor_target(obs))
    assert (q2 < q1).all()
    target = model.td_target(obs, rewards, dones, 0.9)
    assert th.allclose(target, rewards + (1 - dones) * 0.9 * th.minimum(q1, q2))
    # one critic: the first factorisation's value, as DDPG
    model.critic_target.n_critics = 1
    assert th.allclose(model.td_target(obs, rewards, dones, 0.9), rewards + (1 - dones) * 0.9 * q1)
    model.critic_target.n_critics = 2
    model.target_policy_noise, model.target_noise_clip = 0.3, 0.5
    th.manual_seed(0)
    assert not th.allclose(model.td_target(obs, rewards, dones, 0.9), target)
    model.target_noise_clip = 0.0  # the clip bounds the noise: a zero clip is no smoothing
    assert th.allclose(model.td_target(obs, rewards, dones, 0.9), target)


def test_policy_delay_updates_actor_and_targets_every_other_step() -> None:
    model = fast_model(cls=VDNDDPG, policy_delay=2, policy_kwargs=dict(n_critics=2), target_policy_noise=0.2)
    model.learn(60)  # fills the buffer past learning_starts
    steps = lambda opt: int(next(iter(opt.state.values()))["step"])  # noqa: E731
    actor0, critic0 = steps(model.actor.optimizer), steps(model.critic.optimizer)
    target_before = [p.clone() for p in model.actor_target.parameters()]
    model.train(gradient_steps=4, batch_size=16)
    assert steps(model.critic.optimizer) - critic0 == 4
    assert steps(model.actor.optimizer) - actor0 == 2
    assert any(not th.equal(a, b) for a, b in zip(target_before, model.actor_target.parameters()))


def test_actor_learning_starts_holds_the_actors_while_the_critic_and_its_targets_learn(tmp_path) -> None:
    model = fast_model(cls=VDNDDPG, actor_learning_starts=20)
    model.learn(60)  # past learning_starts: the first gradient steps ran
    assert 0 < model._n_updates < 20, "the test needs the warm-up started and still running after learn()"
    steps = lambda opt: int(next(iter(opt.state.values()), {"step": 0})["step"])  # noqa: E731
    actor_before = [p.clone() for p in model.actor.parameters()]
    critic_target_before = [p.clone() for p in model.critic_target.parameters()]
    done = model._n_updates
    model.train(gradient_steps=20 - done, batch_size=16)  # the rest of the warm-up
    assert all(th.equal(a, b) for a, b in zip(actor_before, model.actor.parameters()))
    assert steps(model.actor.optimizer) == 0
    assert any(not th.equal(a, b) for a, b in zip(critic_target_before, model.critic_target.parameters()))
    model.train(gradient_steps=3, batch_size=16)  # after it, every gradient step updates the actors
    assert steps(model.actor.optimizer) == 3
    model.save(tmp_path / "m")
    assert VDNDDPG.load(tmp_path / "m", env=make_env()).actor_learning_starts == 20


@pytest.mark.parametrize("mixer", ["hgcn", "qmix", "vdn"])
def test_td3_options_round_trip_through_save_load(tmp_path, mixer: str) -> None:
    model = fast_model(mixer=mixer, policy_kwargs=dict(n_critics=2), policy_delay=2, target_policy_noise=0.2,
                       target_noise_clip=0.3)
    model.learn(80)
    model.save(tmp_path / "m")
    loaded = HCMIXDDPG.load(tmp_path / "m", env=make_env())
    assert (loaded.policy_delay, loaded.target_policy_noise, loaded.target_noise_clip) == (2, 0.2, 0.3)
    assert loaded.critic.n_critics == 2
    state_dicts_equal(model.policy.state_dict(), loaded.policy.state_dict())
    assert any("twin_mixers" in k or "twin_q_nets" in k for k in loaded.policy.state_dict())
    loaded.learn(20, reset_num_timesteps=False)  # and it trains on


@pytest.mark.parametrize("share", [True, False])
def test_critic_layer_norm_normalises_the_critics_hidden_layers_and_round_trips(tmp_path, share: bool) -> None:
    plain = fast_model()
    assert not any(isinstance(m, th.nn.LayerNorm) for m in plain.policy.modules())  # off by default
    model = fast_model(policy_kwargs=dict(critic_layer_norm=True, n_critics=2, share_critic_params=share))
    for critic in (model.critic, model.critic_target):
        for q_net in (critic.q_net, *critic.twin_q_nets):
            norms = [m for m in q_net.net if isinstance(m, th.nn.LayerNorm)]
            assert [n.normalized_shape for n in norms] == [(16,), (16,)]  # every hidden layer, not the output
    assert not any(isinstance(m, th.nn.LayerNorm) for m in model.actor.modules())  # the actors are unchanged
    # each hidden pre-activation of each agent's critic has mean 0 and variance 1 before the learned gain and bias
    q_net = model.critic.q_net
    captured = []
    hook = q_net.net[1].register_forward_hook(lambda _m, _i, out: captured.append(out))
    with th.no_grad():
        obs = th.as_tensor(joint_obs(4))
        model.critic.q_tot(obs, model.actor(obs))
    hook.remove()
    out = captured[0]
    th.testing.assert_close(out.mean(-1), th.zeros_like(out.mean(-1)), atol=1e-5, rtol=0)
    th.testing.assert_close(out.var(-1, unbiased=False), th.ones_like(out.mean(-1)), atol=1e-3, rtol=0)
    model.learn(80)
    model.save(tmp_path / "m")
    loaded = HCMIXDDPG.load(tmp_path / "m", env=make_env())
    assert loaded.policy.critic_layer_norm is True
    state_dicts_equal(model.policy.state_dict(), loaded.policy.state_dict())
    loaded.learn(20, reset_num_timesteps=False)
    with pytest.raises(TypeError, match="critic_layer_norm must be a bool"):
        fast_model(policy_kwargs=dict(critic_layer_norm=1))


def test_twin_critics_with_several_copies() -> None:
    model = fast_model(env=make_vec_env(2), policy_kwargs=dict(n_critics=2), target_policy_noise=0.2)
    model.learn(100)
    assert model.num_timesteps == 100 and model.critic.n_critics == 2


# ---------------------------------------------------------------------------------------------- presets / utils
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_accepted(name: str) -> None:
    kwargs = get_preset(name)
    kwargs["learning_starts"] = 20
    model = HCMIXDDPG("MlpPolicy", make_env(), **kwargs)
    model.learn(40)
    assert model.policy.actor.net_arch == [64, 64]


def test_default_preset_is_the_constructor_defaults_and_the_registry_agrees() -> None:
    """One source of defaults: HCMIXDDPG("MlpPolicy", env) and build_model(<mixing algo>) train the same learner."""
    import inspect

    from experiments.algorithms import build_model, resolve_preset

    signature = inspect.signature(HCMIXDDPG.__init__).parameters
    default = get_preset("default")
    for key, value in default.items():
        if key != "policy_kwargs":
            assert signature[key].default == value, key
    assert default["policy_kwargs"]["net_arch"] == [64, 64]  # HCMIXPolicy's default net_arch
    plain = HCMIXDDPG("MlpPolicy", make_env())
    built = build_model("hcmix", TINY)
    for attr in ("learning_rate", "tau", "gamma", "batch_size", "buffer_size", "learning_starts", "max_grad_norm",
                 "epsilon", "action_noise_sigma", "gradient_steps", "reward_centering"):
        assert getattr(built, attr) == getattr(plain, attr), attr
    assert built.train_freq == plain.train_freq
    assert built.policy.actor.net_arch == plain.policy.actor.net_arch
    for algo in ("iddpg", "ddpg", "td3", "sac"):  # the baselines share the values of every common argument
        for key, value in resolve_preset(algo).items():
            if key in resolve_preset("hcmix"):
                assert resolve_preset("hcmix")[key] == value, (algo, key)


def test_the_mixer_sizes_are_mixer_kwargs_stored_and_loaded(tmp_path) -> None:
    model = fast_model()
    assert model.mixer.incidence_name == "softplus"  # HGCNMixer's default
    model.save(tmp_path / "new")
    assert HCMIXDDPG.load(tmp_path / "new").mixer.incidence_name == "softplus"
    relu = fast_model(mixer_kwargs={"incidence": "relu"})
    assert relu.policy_kwargs["mixer_kwargs"] == {"incidence": "relu"}
    relu.save(tmp_path / "relu")
    assert HCMIXDDPG.load(tmp_path / "relu").mixer.incidence_name == "relu"
    # one way: the policy no longer takes the mixer's sizes as arguments of its own
    with pytest.raises(TypeError, match="hgcn_incidence"):
        fast_model(policy_kwargs={"hgcn_incidence": "relu"})
    with pytest.raises(TypeError, match="share_features_extractor"):
        fast_model(policy_kwargs={"share_features_extractor": False})


def test_gradient_norm_clipping_bounds_every_update() -> None:
    model = fast_model(max_grad_norm=1e-3)
    model.learn(80)
    norms: dict[str, list[float]] = {"critic": [], "actor": []}
    for name, net in (("critic", model.critic), ("actor", model.actor)):
        step = net.optimizer.step

        def recording_step(*args, _net=net, _name=name, _step=step, **kwargs):
            grads = [p.grad for p in _net.parameters() if p.grad is not None]
            norms[_name].append(float(th.sqrt(sum((g**2).sum() for g in grads))))
            return _step(*args, **kwargs)

        net.optimizer.step = recording_step
    model.train(gradient_steps=5, batch_size=16)
    assert len(norms["critic"]) == len(norms["actor"]) == 5
    assert max(norms["critic"] + norms["actor"]) <= 1e-3 * (1 + 1e-4)


def test_reward_centering_tracks_the_mean_reward_and_leaves_the_rewards_alone() -> None:
    model = fast_model(reward_centering=0.5)
    model.learn(120)
    assert model.reward_offset is not None
    buffer_mean = float(model.replay_buffer.rewards[: model.replay_buffer.size()].mean())
    assert abs(model.reward_offset - buffer_mean) < 0.5 * abs(buffer_mean) + 0.5
    assert fast_model().reward_offset is None  # off by default: no offset


def test_clip_td_target_clamps_the_bootstrap_to_the_value_range_of_the_sampled_rewards(tmp_path) -> None:
    model = fast_model(clip_td_target=True, gamma=0.9)
    model.learn(120)
    low, high = model.reward_range
    rewards = model.replay_buffer.rewards[: model.replay_buffer.size()]
    assert rewards.min() <= low <= high <= rewards.max()  # the extremes of what was sampled, not more
    obs = th.as_tensor(joint_obs(6))
    r, dones = th.full((6, 1), 0.5), th.zeros((6, 1))
    model.reward_range = (-1.0, -0.5)  # every reward negative: no value may be above -0.5 / (1 - 0.9) = -5
    with th.no_grad():
        model.critic_target.q_net.net[-1].bias.add_(100.0)  # a run-away bootstrap
        raw = model.critic_target.q_tot(obs, model.actor_target(obs))
    assert (raw > -5.0).all()
    assert th.allclose(model.td_target(obs, r, dones, 0.9), r + 0.9 * th.full_like(raw, -5.0))
    model.clip_td_target = False
    assert th.allclose(model.td_target(obs, r, dones, 0.9), r + 0.9 * raw)
    model.clip_td_target = True
    model.save(tmp_path / "m")
    loaded = HCMIXDDPG.load(tmp_path / "m", env=make_env())
    assert loaded.clip_td_target and tuple(loaded.reward_range) == (-1.0, -0.5)  # JSON gives a list
    loaded.learn(20, reset_num_timesteps=False)
    plain = fast_model()
    plain.learn(120)
    assert not plain.clip_td_target and plain.reward_range is None  # off by default


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"clip_td_target": 1}, TypeError, "clip_td_target must be a bool"),
    ({"clip_td_target": True, "n_steps": 3}, ValueError, "n_steps=1"),
    ({"clip_td_target": True, "gamma": 1.0}, ValueError, "gamma < 1"),
])
def test_clip_td_target_is_validated(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        fast_model(**kwargs)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"max_grad_norm": 0.0}, "max_grad_norm"), ({"max_grad_norm": float("nan")}, "max_grad_norm"),
    ({"max_grad_norm": True}, "max_grad_norm"), ({"reward_centering": -0.1}, "reward_centering"),
    ({"reward_centering": 2.0}, "reward_centering"), ({"reward_centering": True}, "reward_centering"),
])
def test_bad_stabilizer_settings_name_the_parameter(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        fast_model(**kwargs)


def test_paper_preset_is_table_2() -> None:
    paper = get_preset("paper")
    assert paper["learning_rate"] == 0.01 and paper["tau"] == 0.5 and paper["epsilon"] == 0.1
    assert paper["buffer_size"] == 10_000 and paper["batch_size"] == 256
    assert paper["policy_kwargs"]["net_arch"] == [64, 64]
    paper["policy_kwargs"]["net_arch"].append(1)
    assert get_preset("paper")["policy_kwargs"]["net_arch"] == [64, 64]  # a copy
    with pytest.raises(ValueError, match="preset"):
        get_preset("fast")


def test_resampled_preset_is_hypothesis_2_with_critic_layer_norm_on_one_copy_and_the_defaults_on_many() -> None:
    """The changing-layouts preset: on one copy the defaults with TD3's options, critic layer norm and a gradient
    step every 4 env steps, the slow target kept; on n copies the defaults at one gradient step per 4 env steps."""
    one = get_preset("resampled")
    default = get_preset("default")
    assert one["train_freq"] == 4 and one["gradient_steps"] == 1
    assert one["policy_delay"] == 2 and one["target_policy_noise"] == 0.2
    assert one["policy_kwargs"] == {"net_arch": [64, 64], "n_critics": 2, "critic_layer_norm": True}
    assert one["tau"] == default["tau"] == 0.001 and one["gamma"] == default["gamma"]
    assert get_preset("resampled", n_envs=1) == one
    sixteen = get_preset("resampled", n_envs=16)
    assert sixteen == {**default, "train_freq": 1, "gradient_steps": 4}  # the measured 16-copy setting
    two = get_preset("resampled", n_envs=2)
    assert (two["train_freq"], two["gradient_steps"]) == (2, 1)  # 1 update per 4 env steps, as on one copy
    four = get_preset("default", n_envs=4)
    assert (four["train_freq"], four["gradient_steps"]) == (1, 4)  # any preset: the same updates per env step
    assert get_preset("mpe", n_envs=16)["gradient_steps"] == 4 and get_preset("mpe", n_envs=16)["gamma"] == 0.95


def test_residual_preset_is_the_measured_setting_on_four_copies() -> None:
    """The residual-actions preset: the defaults with a short horizon, the pull towards the teacher and a critic
    warm-up; on 4 copies one gradient step per vector step, as measured (docs/ALGORITHMS.md)."""
    from experiments.algorithms import resolve_preset

    default = get_preset("default")
    changed = {"gamma": 0.5, "actor_reg_coef": 1.0, "actor_learning_starts": 2_500}
    assert get_preset("residual") == {**default, **changed, "train_freq": 4}
    assert get_preset("residual", n_envs=4) == {**default, **changed, "train_freq": 1, "gradient_steps": 1}
    assert resolve_preset("vdn", "residual", n_envs=4) == get_preset("residual", n_envs=4)
    with pytest.raises(ValueError, match="preset 'residual' is for .*measured with residual actions"):
        resolve_preset("iddpg", "residual")


def test_per_copies_rejects_what_cannot_keep_the_ratio() -> None:
    from sb3_hcmix.presets import per_copies

    with pytest.raises(ValueError, match="n_envs=3"):
        get_preset("resampled", n_envs=3)  # 3 env steps per vector step; 1 update per 4 has no whole schedule
    with pytest.raises(ValueError, match="n_envs must be >= 1, got 0"):
        get_preset("resampled", n_envs=0)
    with pytest.raises(TypeError, match="n_envs must be an int"):
        get_preset("resampled", n_envs=2.0)
    with pytest.raises(TypeError, match="train_freq"):
        per_copies({"train_freq": (1, "episode")}, 4)


def test_resampled_preset_trains_on_copies_and_round_trips(tmp_path) -> None:
    kwargs = get_preset("resampled", n_envs=2)
    kwargs["learning_starts"] = 20
    model = HCMIXDDPG("MlpPolicy", make_vec_env(2), **kwargs)
    model.learn(60)
    assert model.train_freq.frequency == 2 and model.critic.n_critics == 1
    one = get_preset("resampled")
    one["learning_starts"] = 20
    model = HCMIXDDPG("MlpPolicy", make_env(), **one)
    model.learn(60)
    assert model.train_freq.frequency == 4 and model.critic.n_critics == 2 and model.policy.critic_layer_norm
    model.save(tmp_path / "m.zip")
    loaded = HCMIXDDPG.load(tmp_path / "m.zip")
    assert loaded.policy_delay == 2 and loaded.policy.critic_layer_norm and loaded.target_policy_noise == 0.2


def test_torch_threads(monkeypatch) -> None:
    monkeypatch.delenv(TORCH_THREADS_ENV_VAR, raising=False)
    assert resolve_torch_threads(None) == 1
    monkeypatch.setenv(TORCH_THREADS_ENV_VAR, "2")
    assert resolve_torch_threads(None) == 2
    assert resolve_torch_threads(3) == 3
    monkeypatch.setenv(TORCH_THREADS_ENV_VAR, "x")
    with pytest.raises(ValueError, match=TORCH_THREADS_ENV_VAR):
        resolve_torch_threads(None)
    monkeypatch.delenv(TORCH_THREADS_ENV_VAR)
    try:
        assert set_torch_threads(2) == 2
        fast_model()  # building a model leaves torch's global thread count alone (as SB3 does)
        assert th.get_num_threads() == 2
        assert set_torch_threads(0) == 2  # <= 0 leaves it alone
    finally:
        th.set_num_threads(1)


# ---------------------------------------------------------------------------------------------- learning
# A small, dense scenario so that a short run has a clear signal: 3 AeBSs and 10 UEs (fixed, ue_seed 0) on 400 m x
# 400 m, 20-step episodes, at most 20 m per step (so exploring never costs the ~8 kW of a 100 m/s flight). Random
# layouts score ~5.2 Mbit/J here, k-means ~11.7, the optimiser ~17. Tuned over training seeds 0-7: after 4,000 steps
# the deployment EE is 1.22-1.68x the random mean (mean 1.45x; seeds 0 and 1: 1.51x and 1.33x). Fewer steps, a
# gradient step every env step, lr 2e-3 or gamma 0.95 / noise 0.2 were less robust; VDN-DDPG with the same settings
# stays at or below random.
LEARN_CONFIG = AeBSConfig(n_aebs=3, n_ues=10, max_steps=20, area_m=400.0, max_step_m=20.0)
LEARN_KWARGS: dict = dict(
    learning_rate=1e-3,
    buffer_size=20_000,
    learning_starts=400,
    batch_size=64,
    tau=0.01,
    gamma=0.9,
    train_freq=2,
    gradient_steps=1,
    action_noise_sigma=0.3,
    policy_kwargs=dict(net_arch=[32, 32]),
)
LEARN_STEPS = 4_000
LEARN_MARGIN = 1.15


def deployment_ee(model: HCMIXDDPG, config: AeBSConfig, n_episodes: int = 8, seed: int = 10_000) -> tuple[float, float]:
    """Mean hover EE (Mbit/J) of the final positions of deterministic episodes, and the mean of random layouts.

    Each evaluation episode starts from a fresh random layout (and transmit powers); the random reference is the
    mean hover EE of 300 random layouts with that episode's UEs and transmit powers (docs/MODEL.md section 9).
    """
    env = MultiAeBSJointEnv(config)
    final, random = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        random.append(refs.mean_random_ee(env.ue_xy, env.tx_power_w, config, np.random.default_rng(episode), 300))
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        hover = evaluate_deployment(env.aebs_xy, env.ue_xy, env.tx_power_w, config).energy_efficiency
        assert np.isclose(hover * 1e-6, info["hover_ee_mbit_per_j"])
        final.append(hover)
    return float(np.mean(final)) * 1e-6, float(np.mean(random)) * 1e-6


@pytest.mark.parametrize("seed", [0, 1])
def test_hcmix_learns_a_better_than_random_deployment(seed: int) -> None:
    model = HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(LEARN_CONFIG), seed=seed, **LEARN_KWARGS)
    model.learn(LEARN_STEPS)
    learned, random = deployment_ee(model, LEARN_CONFIG)
    assert learned > LEARN_MARGIN * random, f"seed {seed}: deployment EE {learned:.3f} vs random {random:.3f} Mbit/J"


def test_foreach_polyak_update_is_bitwise_sb3_polyak_update() -> None:
    """The fused Polyak update of train() gives exactly SB3's polyak_update result."""
    from stable_baselines3.common.utils import polyak_update

    from sb3_hcmix.hcmix.hcmix import _polyak_update_foreach

    gen = th.Generator().manual_seed(3)
    shapes = [(4, 5), (7,), (2, 3, 6), (1,)]
    params = [th.randn(s, generator=gen) for s in shapes]
    targets = [th.randn(s, generator=gen) for s in shapes]
    expected = [t.clone() for t in targets]
    polyak_update(params, expected, 0.005)
    _polyak_update_foreach(params, targets, 0.005)
    for got, want in zip(targets, expected):
        assert th.equal(got, want)


# ============================================================================================== issue 12: loading
@pytest.fixture(scope="module")
def saved_hcmix(tmp_path_factory):
    """An (untrained) HCMIX-DDPG file and its replay buffer."""
    from sb3_hcmix.hcmix import HCMIXDDPG

    folder = tmp_path_factory.mktemp("saved")
    model = HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(AeBSConfig(n_aebs=2, n_ues=5, max_steps=5)), buffer_size=50,
                      device="cpu")
    model.save(folder / "model.zip")
    model.save_replay_buffer(folder / "buffer.pkl")
    return folder


def _rewrite_zip(src, dst, change):
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = change(item.filename, zin.read(item.filename))
            if data is not None:
                zout.writestr(item, data)


def test_load_with_the_class_of_another_mixer_refuses(saved_hcmix):
    from experiments.algorithms import load_model
    from sb3_hcmix.hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG

    path = saved_hcmix / "model.zip"
    assert HCMIXDDPG.load(path, device="cpu").policy_kwargs["mixer"] == "hgcn"
    for cls in (VDNDDPG, QMIXDDPG):
        with pytest.raises(TypeError, match="'hgcn' mixer: load it with HCMIXDDPG.load"):
            cls.load(path, device="cpu")
    for algo in ("vdn", "ddpg", "sac"):
        with pytest.raises(TypeError):
            load_model(algo, str(path), device="cpu")


@pytest.mark.parametrize("damage", ["truncated", "bad_json", "missing_member", "bad_tensor_file", "missing"])
def test_damaged_model_file_is_one_line_naming_it(saved_hcmix, tmp_path, damage):
    from sb3_hcmix.hcmix import HCMIXDDPG

    good, bad = saved_hcmix / "model.zip", tmp_path / "model.zip"
    if damage == "truncated":
        bad.write_bytes(good.read_bytes()[:400])
    elif damage == "bad_json":
        _rewrite_zip(good, bad, lambda n, d: b"{not json" if n == "data" else d)
    elif damage == "missing_member":
        _rewrite_zip(good, bad, lambda n, d: None if n.startswith("critic.optimizer") else d)
    elif damage == "bad_tensor_file":
        _rewrite_zip(good, bad, lambda n, d: d[:40] + b"x" * 64 if n == "policy.pth" else d)
    error = FileNotFoundError if damage == "missing" else ValueError
    with pytest.raises(error) as info:
        HCMIXDDPG.load(bad, device="cpu")
    text = str(info.value)
    assert "model.zip" in text and "model.zip.zip" not in text and "\n" not in text
    assert "weights_only" not in text  # torch's advice would run whatever the file holds
    assert info.value.__cause__ is None


def test_damaged_replay_buffer_is_one_line_and_keeps_the_buffer(saved_hcmix, tmp_path):
    from sb3_hcmix.hcmix import HCMIXDDPG

    model = HCMIXDDPG.load(saved_hcmix / "model.zip", device="cpu")
    model.load_replay_buffer(saved_hcmix / "buffer.pkl")
    buffer = model.replay_buffer
    (tmp_path / "buffer.pkl").write_bytes(b"garbage" * 10)
    (tmp_path / "other.pkl").write_bytes(__import__("pickle").dumps({"not": "a buffer"}))
    for name in ("buffer.pkl", "other.pkl"):
        with pytest.raises(ValueError, match=f"replay buffer file .*{name}.* is damaged"):
            model.load_replay_buffer(tmp_path / name)
        assert model.replay_buffer is buffer
    with pytest.raises(FileNotFoundError, match="'[^']*nothing' does not exist"):
        model.load_replay_buffer(str(tmp_path / "nothing"))


# ---------------------------------------------------------------------------------------------- counterfactuals
def test_counterfactual_actions_store_what_the_env_simulates_from_each_state() -> None:
    """Every env step adds k transitions from the state before it, with perturbed actions, holding exactly what
    the env's simulate_actions gives for them (replayed on a twin env), then the real transition."""
    from env.vec_env import AeBSVecEnv, make_aebs_vec_env

    k, n = 3, 2
    model = VDNDDPG("MlpPolicy", make_aebs_vec_env(TINY, n, seed=4), counterfactual_actions=k,
                    counterfactual_noise=0.2, seed=0, **{**FAST, "learning_starts": 10_000})
    model.learn(30 * n)  # warm-up only: no gradient step changes what is stored
    buffer = model.replay_buffer
    assert buffer.pos == 30 * (k + 1)
    twin = AeBSVecEnv(TINY, n)
    twin.seed(0)  # the model's seed reseeds its env
    obs = twin.reset()
    for t in range(30):
        rows = slice(t * (k + 1), (t + 1) * (k + 1))
        np.testing.assert_array_equal(buffer.observations[rows], np.broadcast_to(obs, (k + 1, *obs.shape)))
        actions = buffer.actions[rows]  # (k + 1, n, d): k counterfactuals, then the action taken
        assert np.all(np.abs(actions) <= 1.0) and not np.array_equal(actions[0], actions[k])
        env_actions = model.policy.unscale_action(actions)  # what SB3 hands the env for a stored action
        next_obs, rewards, terminated = twin.simulate_actions(env_actions[:k].transpose(1, 0, 2))
        np.testing.assert_array_equal(buffer.next_observations[rows][:k], next_obs.transpose(1, 0, 2))
        np.testing.assert_array_equal(buffer.rewards[rows][:k], rewards.T)
        np.testing.assert_array_equal(buffer.dones[rows][:k], terminated.T.astype(np.float32))
        assert not buffer.timeouts[rows][:k].any()
        obs, step_rewards, _, _ = twin.step(env_actions[k])
        np.testing.assert_array_equal(buffer.rewards[rows][k], step_rewards)
    # the perturbations are Gaussian of the given scale around the action taken (before clipping)
    offsets = (buffer.actions[: buffer.pos].reshape(30, k + 1, -1)[:, :k]
               - buffer.actions[: buffer.pos].reshape(30, k + 1, -1)[:, k:])
    inside = np.abs(buffer.actions[: buffer.pos].reshape(30, k + 1, -1)[:, :k]) < 1.0
    assert np.std(offsets[inside]) == pytest.approx(0.2, rel=0.1)


def test_counterfactual_actions_train_and_round_trip(tmp_path) -> None:
    from env.vec_env import make_aebs_vec_env

    model = HCMIXDDPG("MlpPolicy", make_aebs_vec_env(TINY, 2, seed=0), counterfactual_actions=2,
                      counterfactual_noise=0.3, seed=0, **FAST)
    model.learn(120)
    assert model._n_updates > 0 and model.replay_buffer.pos == 60 * 3
    model.save(tmp_path / "m")
    loaded = HCMIXDDPG.load(tmp_path / "m", env=make_aebs_vec_env(TINY, 2, seed=1))
    assert (loaded.counterfactual_actions, loaded.counterfactual_noise) == (2, 0.3)
    loaded.learn(20)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"counterfactual_actions": -1}, "counterfactual_actions must be an integer >= 0"),
    ({"counterfactual_actions": 1.5}, "counterfactual_actions must be an integer >= 0"),
    ({"counterfactual_actions": True}, "counterfactual_actions must be an integer >= 0"),
    ({"counterfactual_actions": 2, "counterfactual_noise": 0.0}, "counterfactual_noise must be a finite number > 0"),
    ({"counterfactual_noise": float("nan")}, "counterfactual_noise must be a finite number > 0"),
    ({"counterfactual_actions": 2, "n_steps": 3}, "counterfactual_actions > 0 needs n_steps=1"),
    ({"counterfactual_actions": 2, "optimize_memory_usage": True, "replay_buffer_kwargs": {
        "handle_timeout_termination": False}}, "needs optimize_memory_usage=False"),
])
def test_counterfactual_settings_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        VDNDDPG("MlpPolicy", DummyVecEnv([make_env]), **FAST, **kwargs)


def test_counterfactual_actions_need_an_env_that_simulates_them() -> None:
    model = VDNDDPG("MlpPolicy", DummyVecEnv([make_env]), counterfactual_actions=2, **FAST)
    with pytest.raises(ValueError, match=r"counterfactual_actions=2 needs an env with simulate_actions\(actions\)"
                                         r".*got MultiAeBSJointEnv"):
        model.learn(10)
    assert model.num_timesteps == 0
