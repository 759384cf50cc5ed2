"""IPPO: SB3 PPO with SuperSuit parameter sharing, generic (``sb3_hcmix.ippo``) and in the registry (``build_model``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from env import AeBSConfig, MultiAeBSParallelEnv
from env.evaluation import evaluate_deployment_policy
from experiments.algorithms import build_model, load_model, resolve_preset, steps_per_env_step, to_sb3_units
from sb3_hcmix.ippo import make_ippo

torch.set_num_threads(1)

CFG = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5)
M = CFG.n_aebs


def test_build_model_ippo_trains_saves_loads_and_is_evaluated_by_the_common_protocol(tmp_path) -> None:
    hp = {**resolve_preset("ippo"), "n_steps": 10, "batch_size": 15}
    total, sb3_hp = to_sb3_units("ippo", CFG, 40, hp)
    assert total == 40 * M and sb3_hp == hp  # slots are counted; n_steps is per slot already
    assert steps_per_env_step("ippo", CFG) == M
    model = build_model("ippo", CFG, sb3_hp, seed=0, n_envs=2, device="cpu")
    assert isinstance(model, PPO) and model.get_env().num_envs == 2 * M
    model.learn(total)
    assert model.num_timesteps == 40 * M  # 2 rollouts of 10 vector steps of 2 copies x M slots
    model.save(tmp_path / "ippo.zip")
    loaded = load_model("ippo", str(tmp_path / "ippo.zip"), device="cpu")
    first = evaluate_deployment_policy(model, CFG, n_episodes=2, seed=7)
    again = evaluate_deployment_policy(loaded, CFG, n_episodes=2, seed=7)
    assert first.interface == "per_agent"  # one shared policy queried on the stacked agent observations
    np.testing.assert_array_equal(first.deployment_ee_mbit_per_j, again.deployment_ee_mbit_per_j)
    assert np.isfinite(first.deployment_ee_mbit_per_j).all()


def test_a_model_file_of_another_algorithm_is_refused_as_ippo(tmp_path) -> None:
    other = build_model("ddpg", CFG, {**resolve_preset("ddpg"), "buffer_size": 100}, seed=0, device="cpu")
    other.save(tmp_path / "ddpg.zip")
    with pytest.raises(TypeError, match="not a IPPO"):
        load_model("ippo", str(tmp_path / "ddpg.zip"), device="cpu")


def test_the_rollout_holds_every_agent_and_restarts_at_each_episode_end() -> None:
    """The adapter steps all agents of all copies: a rollout of n_steps x (copies x M) transitions, episode starts
    every ``max_steps`` vector steps, one team reward shared by the agents of a copy, truncation bootstrapped."""
    n_steps = 3 * CFG.max_steps
    model = build_model("ippo", CFG, {**resolve_preset("ippo"), "n_steps": n_steps, "batch_size": 30}, seed=1,
                        n_envs=2, device="cpu")
    model.learn(1)  # one rollout, then one training round
    buf = model.rollout_buffer  # after training: observations and actions flattened over (step, slot)
    assert buf.observations.shape == (n_steps * 2 * M, CFG.agent_obs_dim)
    assert buf.actions.shape == (n_steps * 2 * M, 2)
    starts = buf.episode_starts.astype(bool)
    assert starts.shape == (n_steps, 2 * M)
    assert starts[:: CFG.max_steps].all() and starts.sum() == 3 * 2 * M  # every slot restarts with its copy
    rewards = buf.rewards.reshape(n_steps, 2, M)
    last = (np.arange(n_steps) + 1) % CFG.max_steps == 0
    # one team reward for the agents of a copy, except at the episodes' last steps: there PPO has added
    # gamma * V(terminal observation of each agent) because the time limit truncated the episode
    np.testing.assert_array_equal(rewards[~last], np.repeat(rewards[~last][:, :, :1], M, axis=2))
    assert (np.ptp(rewards[last], axis=2) > 0).all()
    venv = model.get_env()
    venv.seed(1)
    venv.reset()
    for _ in range(CFG.max_steps - 1):
        _, _, dones, _ = venv.step(np.zeros((2 * M, 2), dtype=np.float32))
        assert not dones.any()
    _, _, dones, infos = venv.step(np.zeros((2 * M, 2), dtype=np.float32))
    assert dones.all()
    assert all(info["TimeLimit.truncated"] and info["terminal_observation"].shape == (CFG.agent_obs_dim,)
               for info in infos)


def test_ippo_rejects_action_noise_naming_the_parameter() -> None:
    with pytest.raises(ValueError, match="action_noise_sigma does not apply to IPPO"):
        build_model("ippo", CFG, {**resolve_preset("ippo"), "action_noise_sigma": 0.1}, seed=0, device="cpu")


def test_the_ippo_preset_is_one_aebs_episode_per_rollout() -> None:
    for source in ("default", "paper", "long"):
        hp = resolve_preset("ippo", source)
        assert hp["n_steps"] == AeBSConfig().max_steps and hp["policy_kwargs"]["net_arch"] == [64, 64]
    assert resolve_preset("ippo", "long")["learning_rate"] == f"lin_{resolve_preset('ippo')['learning_rate']!r}"


def test_make_ippo_on_an_env_nobody_here_wrote() -> None:
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4", reason="mpe2 is a test extra (Python >= 3.11)")
    env = simple_spread_v4.parallel_env(N=3, max_cycles=5, continuous_actions=True)
    model = make_ippo(env, n_copies=2, seed=0, n_steps=5, batch_size=15, device="cpu")
    assert model.get_env().num_envs == 2 * 3 and model.policy_kwargs["net_arch"] == [64, 64]
    model.learn(60)
    assert model.num_timesteps == 60


def test_make_ippo_bad_input() -> None:
    with pytest.raises(TypeError, match="parallel_env must be a PettingZoo ParallelEnv"):
        make_ippo(object())
    with pytest.raises(ValueError, match="n_copies must be an int >= 1"):
        make_ippo(MultiAeBSParallelEnv(CFG), n_copies=0)
