"""ISAC: SB3 SAC with SuperSuit parameter sharing, generic (``sb3_hcmix.isac``) and in the registry (``build_model``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from env import AeBSConfig, MultiAeBSParallelEnv
from env.evaluation import evaluate_deployment_policy
from experiments.algorithms import build_model, load_model, resolve_preset, steps_per_env_step, to_sb3_units
from sb3_hcmix.isac import make_isac

torch.set_num_threads(1)

CFG = AeBSConfig(n_aebs=3, n_ues=20, max_steps=5)
M = CFG.n_aebs


def test_build_model_isac_trains_saves_loads_and_is_evaluated_by_the_common_protocol(tmp_path) -> None:
    hp = {**resolve_preset("isac"), "learning_starts": 4, "buffer_size": 200, "batch_size": 16}
    total, sb3_hp = to_sb3_units("isac", CFG, 20, hp)
    # slots are counted: the budget, the warm-up and the buffer are in agent slots, as for IDDPG
    assert total == 20 * M and sb3_hp["learning_starts"] == 4 * M and sb3_hp["buffer_size"] == 200 * M
    assert steps_per_env_step("isac", CFG) == M
    model = build_model("isac", CFG, sb3_hp, seed=0, n_envs=2, device="cpu")
    assert isinstance(model, SAC) and model.get_env().num_envs == 2 * M
    assert model.policy_kwargs["net_arch"] == [64, 64]
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total)
    assert model.num_timesteps == 20 * M
    assert any(not torch.equal(a, b) for a, b in zip(before, model.actor.parameters()))  # it trained
    # every agent slot's transitions are in the one replay buffer: (vector steps, copies x M slots)
    assert model.replay_buffer.observations.shape[1:] == (2 * M, CFG.agent_obs_dim)
    assert model.replay_buffer.size() == 20 // 2
    model.save(tmp_path / "isac.zip")
    loaded = load_model("isac", str(tmp_path / "isac.zip"), device="cpu")
    first = evaluate_deployment_policy(model, CFG, n_episodes=2, seed=7)
    again = evaluate_deployment_policy(loaded, CFG, n_episodes=2, seed=7)
    assert first.interface == "per_agent"  # one shared policy queried on the stacked agent observations
    np.testing.assert_array_equal(first.deployment_ee_mbit_per_j, again.deployment_ee_mbit_per_j)
    assert np.isfinite(first.deployment_ee_mbit_per_j).all()


def test_a_model_file_of_another_algorithm_is_refused_as_isac(tmp_path) -> None:
    other = build_model("ddpg", CFG, {**resolve_preset("ddpg"), "buffer_size": 100}, seed=0, device="cpu")
    other.save(tmp_path / "ddpg.zip")
    with pytest.raises(TypeError, match="not a ISAC"):
        load_model("isac", str(tmp_path / "ddpg.zip"), device="cpu")


def test_isac_rejects_action_noise_naming_the_parameter() -> None:
    with pytest.raises(ValueError, match="action_noise_sigma does not apply to ISAC"):
        build_model("isac", CFG, {**resolve_preset("isac"), "action_noise_sigma": 0.1}, seed=0, device="cpu")
    with pytest.raises(ValueError, match="action_noise does not apply to ISAC"):
        make_isac(MultiAeBSParallelEnv(CFG), action_noise=object())


def test_the_isac_presets_share_the_other_learners_values() -> None:
    default, sac = resolve_preset("isac"), resolve_preset("sac")
    assert default == sac  # the same keywords as joint SAC: only the policy's inputs and outputs differ
    assert resolve_preset("isac", "paper") == resolve_preset("sac", "paper")
    assert resolve_preset("isac", "long")["learning_rate"] == f"lin_{default['learning_rate']!r}"


def test_make_isac_on_an_env_nobody_here_wrote() -> None:
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4", reason="mpe2 is a test extra (Python >= 3.11)")
    env = simple_spread_v4.parallel_env(N=3, max_cycles=5, continuous_actions=True)
    model = make_isac(env, n_copies=2, seed=0, learning_starts=12, batch_size=8, device="cpu")
    assert model.get_env().num_envs == 2 * 3 and model.policy_kwargs["net_arch"] == [64, 64]
    model.learn(60)
    assert model.num_timesteps == 60


def test_make_isac_bad_input() -> None:
    with pytest.raises(TypeError, match="parallel_env must be a PettingZoo ParallelEnv"):
        make_isac(object())
    with pytest.raises(ValueError, match="n_copies must be an int >= 1"):
        make_isac(MultiAeBSParallelEnv(CFG), n_copies=0)
