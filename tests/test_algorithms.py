"""The algorithm registry: every name builds the right model, presets carry the paper's Table 2, bad input errors."""

from __future__ import annotations

import pytest
from stable_baselines3 import DDPG, SAC, TD3

from env import AeBSConfig
from sb3_hcmix import HCMIXDDPG
from sb3_hcmix.algorithms import ALGOS, MIXER_OF, build_model, preset_hyperparams

TINY = AeBSConfig(n_aebs=3, n_ues=10, max_steps=5)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_builds_and_learns_a_few_steps(algo: str) -> None:
    hp = preset_hyperparams(algo)
    hp.update(learning_starts=10, buffer_size=500, batch_size=8)
    model = build_model(algo, TINY, hp, seed=0, n_envs=2, device="cpu")
    expected = {"iddpg": DDPG, "ddpg": DDPG, "td3": TD3, "sac": SAC}.get(algo, HCMIXDDPG)
    assert isinstance(model, expected)
    if algo in MIXER_OF:
        assert model.policy_kwargs["mixer"] == MIXER_OF[algo]
    # IDDPG: one VecEnv slot per agent of each copy
    assert model.get_env().num_envs == (2 * TINY.n_aebs if algo == "iddpg" else 2)
    model.learn(30)
    assert model.num_timesteps >= 30


def test_paper_preset_is_table_2() -> None:
    for algo in ("hcmix", "qmix", "vdn"):
        hp = preset_hyperparams(algo, "paper")
        assert hp["learning_rate"] == 0.01 and hp["tau"] == 0.5 and hp["epsilon"] == 0.1
        assert hp["buffer_size"] == 10_000 and hp["batch_size"] == 256 and hp["net_arch"] == [64, 64]
    assert "epsilon" not in preset_hyperparams("ddpg", "paper")


@pytest.mark.parametrize("algo", ["hcmix", "iddpg", "ddpg"])
def test_noise_std_zero_disables_exploration_noise(algo: str) -> None:
    hp = preset_hyperparams(algo)
    hp["noise_std"] = 0.0
    assert build_model(algo, TINY, hp, seed=0, device="cpu").action_noise is None


def test_bad_input_errors_name_the_parameter() -> None:
    with pytest.raises(ValueError, match="algo must be one of"):
        build_model("maddpg", TINY)
    with pytest.raises(ValueError, match="n_envs"):
        build_model("ddpg", TINY, n_envs=0)
    with pytest.raises(TypeError, match="config"):
        build_model("ddpg", {"n_aebs": 3})
    with pytest.raises(ValueError, match="noise_std"):
        build_model("sac", TINY, {"noise_std": 0.1})
    with pytest.raises(ValueError, match="noise_std"):
        build_model("ddpg", TINY, {"noise_std": -1.0})
    with pytest.raises(ValueError, match="preset"):
        preset_hyperparams("ddpg", "fast")
