"""IDDPG through SuperSuit: the defects of the stock path (so an upgrade that changes them is noticed) and the fixes.

Each defect has a pair of tests: ``test_stock_*`` shows the raw SuperSuit 3.11 path still has it, ``test_adapter_*``
shows :class:`sb3_hcmix.vec_env.SuperSuitVecEnv` fixes it. If a ``test_stock_*`` test starts failing after an
upgrade, the defect is gone upstream: re-check whether the adapter's fix is still needed (and still harmless).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import supersuit
import torch
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3 import DDPG
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from env import AeBSConfig, MultiAeBSParallelEnv
from sb3_hcmix.iddpg import iddpg_actions, make_iddpg
from sb3_hcmix.vec_env import SuperSuitVecEnv, make_shared_policy_env

# Small networks on 2 cores: one torch thread is ~10x faster than the default (ALGORITHMS.md).
torch.set_num_threads(1)

CFG = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5)
M = CFG.n_aebs
#: Small replay buffer: SB3's default of 1e6 transitions is pointless for a few hundred steps.
SMALL = {"buffer_size": 2_000}


def slots_env(config: AeBSConfig = CFG, n_envs: int = 1, seed: int | None = None,
              render_mode: str | None = None) -> SuperSuitVecEnv:
    """The IDDPG training env of ``build_model``: ``n_envs`` copies of the AeBS parallel env, one slot per agent."""
    return make_shared_policy_env(MultiAeBSParallelEnv(config, render_mode=render_mode), n_envs, seed)


def stock_sb3_env(n_copies: int = 1):
    return supersuit.concat_vec_envs_v1(
        supersuit.pettingzoo_env_to_vec_env_v1(MultiAeBSParallelEnv(CFG)), n_copies, base_class="stable_baselines3"
    )


def stock_gymnasium_env(n_copies: int = 2):
    return supersuit.concat_vec_envs_v1(
        supersuit.pettingzoo_env_to_vec_env_v1(MultiAeBSParallelEnv(CFG)), n_copies, base_class="gymnasium"
    )


def reference_obs(seed: int) -> np.ndarray:
    """Stacked (M, obs_dim) observations of a plain parallel env reset with ``seed``."""
    env = MultiAeBSParallelEnv(CFG)
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents])


def run_episode(venv, n_slots: int) -> tuple[list[np.ndarray], list]:
    """One full episode (max_steps vector steps) of zero actions; (observations per step, step returns)."""
    outs = []
    for _ in range(CFG.max_steps):
        outs.append(venv.step(np.zeros((n_slots, 2), dtype=np.float32)))
    return outs


# ============================================================================================== defect 1: seeding
def test_stock_sb3_wrapper_cannot_be_seeded():
    with pytest.raises(AttributeError, match="seed"):
        DDPG("MlpPolicy", stock_sb3_env(), seed=0, **SMALL)


def test_stock_sb3_wrapper_reset_with_seed_fails():
    with pytest.raises(AttributeError, match="seed"):
        stock_sb3_env().reset(seed=0)


def test_adapter_accepts_ddpg_seed_and_forwards_seed_plus_copy_index():
    venv = slots_env(CFG, n_envs=2)
    model = DDPG("MlpPolicy", venv, seed=7, **SMALL)  # SB3 calls venv.seed(7)
    obs = model.get_env().reset()
    assert obs.shape == (2 * M, CFG.agent_obs_dim)
    np.testing.assert_array_equal(obs[:M], reference_obs(7))
    np.testing.assert_array_equal(obs[M:], reference_obs(8))
    # Seeds are used once (SB3 semantics): the next reset continues each copy's own stream.
    again = venv.reset()
    assert not np.array_equal(again[:M], obs[:M])


def test_adapter_seed_returns_one_seed_per_slot():
    venv = slots_env(CFG, n_envs=2)
    assert venv.seed(10) == [10] * M + [11] * M


def test_adapter_forwards_options_once():
    class Recording(MultiAeBSParallelEnv):
        def reset(self, seed=None, options=None):
            # On the instance: the copies are cloudpickle clones, a closure over a list would be cloned too.
            self.__dict__.setdefault("seen", []).append(options)
            return super().reset(seed=seed, options=options)

    venv = SuperSuitVecEnv(Recording(CFG), n_copies=2)
    venv.set_options({"tag": 1})
    venv.reset()
    venv.reset()
    assert [env.seen for env in venv.parallel_envs] == [[{"tag": 1}, None]] * 2
    venv.set_options([{"tag": 1}] * M + [{"tag": 2}] * (M - 1) + [{"tag": 3}])
    with pytest.raises(ValueError, match="equal options"):
        venv.reset()


# ============================================================================================== defect 2: time limits
def test_stock_wrapper_stores_time_limit_as_terminal():
    env = stock_sb3_env()
    env.reset()
    *_, (obs, rewards, dones, infos) = run_episode(env, M)
    assert dones.all()
    assert all("TimeLimit.truncated" not in info for info in infos)
    # ... so SB3's replay buffer records the 5-step limit as a terminal transition (no bootstrapping).
    model = DDPG("MlpPolicy", stock_sb3_env(), learning_starts=10_000, **SMALL)
    model.learn(total_timesteps=M * CFG.max_steps)
    buf = model.replay_buffer
    assert buf.dones[CFG.max_steps - 1].all()
    assert not buf.timeouts.any()


def test_adapter_marks_time_limit_as_truncation():
    venv = slots_env(CFG, n_envs=2, seed=0)
    venv.reset()
    steps = run_episode(venv, 2 * M)
    for _, _, dones, infos in steps[:-1]:
        assert not dones.any()
        assert not any(info["TimeLimit.truncated"] for info in infos)
    obs, _, dones, infos = steps[-1]
    assert dones.all()
    assert all(info["TimeLimit.truncated"] for info in infos)
    # terminal_observation holds the last observation; obs is already the next episode's first one.
    assert all(info["terminal_observation"].shape == (CFG.agent_obs_dim,) for info in infos)
    assert not np.array_equal(np.stack([i["terminal_observation"] for i in infos]), obs)
    # SB3's replay buffer now knows the limit is a timeout: the TD target bootstraps there.
    model = DDPG("MlpPolicy", slots_env(CFG, seed=0), learning_starts=10_000, **SMALL)
    model.learn(total_timesteps=M * CFG.max_steps)
    buf = model.replay_buffer
    assert buf.dones[CFG.max_steps - 1].all()
    np.testing.assert_array_equal(buf.timeouts[: CFG.max_steps], buf.dones[: CFG.max_steps])


# ============================================================================================== defect 3: clones
def test_stock_unseeded_copies_play_identical_episodes():
    env = stock_gymnasium_env(n_copies=2)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs[:M], obs[M:])
    rng = np.random.default_rng(0)
    for _ in range(CFG.max_steps):
        act = rng.uniform(-1, 1, size=(M, 2)).astype(np.float32)
        obs, rewards, *_ = env.step(np.concatenate([act, act]))
        np.testing.assert_array_equal(obs[:M], obs[M:])
        np.testing.assert_array_equal(rewards[:M], rewards[M:])


def test_adapter_unseeded_copies_differ():
    venv = slots_env(CFG, n_envs=3)
    obs = venv.reset()
    copies = [obs[c * M : (c + 1) * M] for c in range(3)]
    assert not np.array_equal(copies[0], copies[1])
    assert not np.array_equal(copies[1], copies[2])
    tx = venv.get_attr("tx_power_w", [0, M, 2 * M])
    assert not np.array_equal(tx[0], tx[1])
    # Two unseeded adapters differ from each other as well (entropy, not a fixed default seed).
    assert not np.array_equal(slots_env(CFG).reset(), slots_env(CFG).reset())


# ============================================================================================== 4: final-step infos
def test_stock_final_step_info_is_overwritten_by_reset_info():
    env = stock_gymnasium_env(n_copies=1)
    env.reset(seed=0)
    *_, (_, _, _, truncations, infos) = [env.step(np.zeros((M, 2), np.float32)) for _ in range(CFG.max_steps)]
    assert truncations.all()
    assert infos[0]["step"] == 0  # the next episode's reset info, not step max_steps


def test_adapter_keeps_final_step_info_and_reset_info_apart():
    venv = slots_env(CFG, seed=0)
    first = venv.reset()
    assert venv.reset_infos[0]["step"] == 0
    *_, (obs, _, dones, infos) = run_episode(venv, M)
    assert dones.all()
    assert [info["step"] for info in infos] == [CFG.max_steps] * M
    assert [info["step"] for info in venv.reset_infos] == [0] * M
    assert not np.array_equal(obs, first)


# ============================================================================================== VecEnv API
def test_adapter_vecenv_api():
    venv = slots_env(CFG, n_envs=2, seed=0)
    venv.reset()
    assert venv.num_envs == 2 * M and len(venv.parallel_envs) == 2
    assert venv.get_attr("render_mode") == [None] * (2 * M)
    xy = venv.get_attr("aebs_xy", indices=[0, M - 1, M])
    np.testing.assert_array_equal(xy[0], xy[1])  # same copy
    np.testing.assert_array_equal(xy[2], venv.parallel_envs[1].aebs_xy)
    venv.set_attr("marker", 5, indices=M)
    assert venv.get_attr("marker", indices=[M, 2 * M - 1]) == [5, 5]
    assert not hasattr(venv.parallel_envs[0], "marker")
    states = venv.env_method("state", indices=[0, M])
    assert len(states) == 2 and states[0].shape == (CFG.state_dim,)
    calls = []
    venv.set_attr("ping", lambda: calls.append(1) or len(calls))
    assert venv.env_method("ping") == [1] * M + [2] * M  # once per copy, not once per slot
    assert venv.env_is_wrapped(Monitor, indices=0) == [False]
    assert venv.env_is_wrapped(MultiAeBSParallelEnv) == [False] * (2 * M)  # the env itself is no wrapper
    assert venv.render() is None
    with pytest.raises(IndexError):
        venv.get_attr("aebs_xy", indices=2 * M)
    venv.close()


def test_adapter_sees_user_wrappers():
    class Tag(BaseParallelWrapper):
        pass

    venv = SuperSuitVecEnv(Tag(MultiAeBSParallelEnv(CFG)))
    assert venv.env_is_wrapped(Tag) == [True] * M
    assert venv.env_is_wrapped(Monitor) == [False] * M
    venv.seed(0)
    np.testing.assert_array_equal(venv.reset(), reference_obs(0))
    assert venv.get_attr("config", indices=0) == [CFG]  # looked up through the wrapper


def test_adapter_rejects_bad_arguments():
    with pytest.raises(TypeError):
        SuperSuitVecEnv(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_copies"):
        SuperSuitVecEnv(MultiAeBSParallelEnv(CFG), n_copies=0)
    with pytest.raises(ValueError, match="n_copies must be an int >= 1"):
        make_iddpg(MultiAeBSParallelEnv(CFG), n_copies=0)
    with pytest.raises(TypeError, match="parallel_env must be a PettingZoo ParallelEnv"):
        make_iddpg(CFG)  # type: ignore[arg-type]  # the AeBS config is build_model's argument, not make_iddpg's


def test_evaluate_policy_counts_each_agent_slot_as_an_episode():
    """The documented caveat: SB3's evaluate_policy sees M 'episodes' in one episode of M agents."""
    model = make_iddpg(MultiAeBSParallelEnv(CFG), seed=0, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "not wrapped with a Monitor"
        rewards, lengths = evaluate_policy(
            model, slots_env(CFG, seed=0), n_eval_episodes=M, return_episode_rewards=True
        )
    assert lengths == [CFG.max_steps] * M  # M "episodes" ...
    assert len(set(rewards)) == 1  # ... that are one episode's team return, M times


# ============================================================================================== make_iddpg
@pytest.mark.parametrize("n_envs", [1, 2])
def test_make_iddpg_trains(n_envs: int):
    model = make_iddpg(MultiAeBSParallelEnv(CFG), n_copies=n_envs, seed=0, learning_starts=60, batch_size=32, **SMALL)
    assert isinstance(model, DDPG)
    assert model.get_env().num_envs == n_envs * M
    assert model.policy.actor.mu[0].in_features == CFG.agent_obs_dim
    assert [m.out_features for m in model.policy.actor.mu if hasattr(m, "out_features")] == [64, 64, 2]
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    assert model._n_updates > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, model.actor.parameters()))
    assert model.replay_buffer.size() * n_envs * M >= 300
    act = iddpg_actions(model, reference_obs(0))
    assert act.shape == (M, 2) and np.all(np.abs(act) <= 1)


def test_make_iddpg_noise_is_independent_per_slot():
    model = make_iddpg(MultiAeBSParallelEnv(CFG), n_copies=2, seed=0, **SMALL)
    noise = model.action_noise()
    assert noise.shape == (2 * M, 2)
    assert len(np.unique(noise[:, 0])) == 2 * M
    assert make_iddpg(MultiAeBSParallelEnv(CFG), action_noise_sigma=None, **SMALL).action_noise is None


def _train(seed: int) -> DDPG:
    model = make_iddpg(MultiAeBSParallelEnv(CFG), n_copies=2, seed=seed, learning_starts=30, batch_size=32, **SMALL)
    model.learn(total_timesteps=150)
    return model


def test_seeded_runs_are_reproducible():
    a, b, c = _train(3), _train(3), _train(4)
    for pa, pb in zip(a.policy.state_dict().values(), b.policy.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    n = a.replay_buffer.size()
    np.testing.assert_array_equal(a.replay_buffer.observations[:n], b.replay_buffer.observations[:n])
    assert not np.array_equal(a.replay_buffer.observations[:n], c.replay_buffer.observations[:n])


def test_adapter_renders_copy_zero():
    venv = slots_env(CFG, n_envs=2, seed=0, render_mode="rgb_array")
    venv.reset()
    frame = venv.render()
    assert isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[-1] == 3
    venv.close()


def test_iddpg_save_and_load_round_trip(tmp_path):
    model = _train(5)
    model.save(tmp_path / "iddpg")
    loaded = DDPG.load(tmp_path / "iddpg", env=slots_env(CFG, n_envs=2, seed=0))
    obs = reference_obs(1)
    np.testing.assert_array_equal(iddpg_actions(loaded, obs), iddpg_actions(model, obs))
    loaded.learn(total_timesteps=2 * M)  # the adapter also serves a loaded model
