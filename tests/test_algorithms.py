"""The algorithm registry: every name builds the right model, presets carry the paper's Table 2, bad input errors."""

from __future__ import annotations

import pytest
from stable_baselines3 import DDPG, PPO, SAC, TD3

from env import AeBSConfig
from experiments.algorithms import ALGOS, MIXER_OF, PER_AGENT_SLOT_ALGOS, build_model, resolve_preset
from sb3_hcmix import HCMIXDDPG

TINY = AeBSConfig(n_aebs=3, n_ues=10, max_steps=5)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_builds_and_learns_a_few_steps(algo: str) -> None:
    hp = resolve_preset(algo)
    # PPO is on-policy: a rollout of n_steps per slot instead of a replay warm-up and buffer
    if algo == "ippo":
        hp.update(n_steps=5, batch_size=10)
    else:
        hp.update(learning_starts=10, buffer_size=500, batch_size=8)
    model = build_model(algo, TINY, hp, seed=0, n_envs=2, device="cpu")
    expected = {"iddpg": DDPG, "ippo": PPO, "isac": SAC, "ddpg": DDPG, "td3": TD3, "sac": SAC}.get(algo, HCMIXDDPG)
    assert isinstance(model, expected)
    if algo in MIXER_OF:
        assert model.policy_kwargs["mixer"] == MIXER_OF[algo]
    # IDDPG, IPPO and ISAC: one VecEnv slot per agent of each copy
    assert model.get_env().num_envs == (2 * TINY.n_aebs if algo in PER_AGENT_SLOT_ALGOS else 2)
    model.learn(30)
    assert model.num_timesteps >= 30


def test_paper_preset_is_table_2() -> None:
    for algo in ("hcmix", "qmix", "vdn"):
        hp = resolve_preset(algo, "paper")
        assert hp["learning_rate"] == 0.01 and hp["tau"] == 0.5 and hp["epsilon"] == 0.1
        assert hp["buffer_size"] == 10_000 and hp["batch_size"] == 256 and hp["policy_kwargs"]["net_arch"] == [64, 64]
    assert "epsilon" not in resolve_preset("ddpg", "paper")


@pytest.mark.parametrize("algo", ALGOS)
def test_long_preset_is_the_tuned_keywords_with_a_decaying_rate(algo: str) -> None:
    """``"long"`` (compare --budget paper): what docs/RESULTS.md "Long runs" measured, rate spelled ``lin_``."""
    from sb3_hcmix.presets import load_tuned_preset

    long = resolve_preset(algo, "long")
    base = {"hcmix": load_tuned_preset("hcmix"), "qmix": load_tuned_preset("qmix"),
            "vdn": load_tuned_preset("hcmix")}.get(algo, resolve_preset(algo, "default"))
    assert long["learning_rate"] == f"lin_{base['learning_rate']!r}"
    assert float(long["learning_rate"][len("lin_"):]) == base["learning_rate"]
    assert long.get("gradient_steps") == (10 if algo in ("iddpg", "isac") else base.get("gradient_steps"))
    rest = {k for k in base if k not in ("learning_rate", "gradient_steps")}
    assert {k: long[k] for k in rest} == {k: base[k] for k in rest}
    assert resolve_preset(algo, "long") is not long  # a fresh copy each time
    long["policy_kwargs"]["net_arch"].append(1)
    assert resolve_preset(algo, "long")["policy_kwargs"] == base["policy_kwargs"]


def test_long_preset_warns_on_another_number_of_copies_as_its_tuned_file_does() -> None:
    import dataclasses

    from experiments.algorithms import preset_origin
    from sb3_hcmix.presets import tuned_config_note

    assert preset_origin("vdn", "long") == ("tuned", "hcmix")
    assert preset_origin("qmix", "long") == ("tuned", "qmix")
    assert preset_origin("ddpg", "long") == ("long", "ddpg")  # the defaults with a decaying rate: nothing tuned
    assert preset_origin("vdn", "tuned") == ("tuned", "vdn")
    local = dataclasses.asdict(AeBSConfig())
    assert "n_envs=16 (this run: 1)" in tuned_config_note(*preset_origin("vdn", "long"), local, n_envs=1)
    assert tuned_config_note(*preset_origin("vdn", "long"), local, n_envs=16) is None
    assert tuned_config_note(*preset_origin("ddpg", "long"), local, n_envs=1) is None


def test_long_preset_keeps_a_rate_that_decays_already(monkeypatch) -> None:
    import experiments.algorithms as algorithms

    monkeypatch.setattr(algorithms, "load_tuned_preset", lambda algo: {"learning_rate": "lin_3e-4", "tau": 0.01})
    assert resolve_preset("qmix", "long") == {"learning_rate": "lin_3e-4", "tau": 0.01}


@pytest.mark.parametrize("algo", ["hcmix", "iddpg", "ddpg"])
def test_noise_sigma_zero_disables_exploration_noise(algo: str) -> None:
    hp = resolve_preset(algo)
    hp["action_noise_sigma"] = 0.0
    assert build_model(algo, TINY, hp, seed=0, device="cpu").action_noise is None


def test_bad_input_errors_name_the_parameter() -> None:
    with pytest.raises(ValueError, match="algo must be one of"):
        build_model("maddpg", TINY)
    with pytest.raises(ValueError, match="n_envs"):
        build_model("ddpg", TINY, n_envs=0)
    with pytest.raises(TypeError, match="config"):
        build_model("ddpg", {"n_aebs": 3})
    with pytest.raises(ValueError, match="action_noise_sigma"):
        build_model("sac", TINY, {"action_noise_sigma": 0.1})
    with pytest.raises(ValueError, match="action_noise_sigma"):
        build_model("ddpg", TINY, {"noise_std": -1.0})  # the earlier spelling is read as action_noise_sigma
    with pytest.raises(ValueError, match="mixer"):
        build_model("vdn", TINY, {"mixer": "qmix"})  # the algorithm names its mixer
    with pytest.raises(FileNotFoundError, match="a preset must be one of"):
        resolve_preset("ddpg", "fast")


@pytest.mark.parametrize("source", ["default", "paper", "long", "tuned"])
@pytest.mark.parametrize("algo", ["hcmix", "qmix", "vdn"])
def test_a_preset_is_the_constructor_keywords_of_the_algorithms_class(algo: str, source: str) -> None:
    """One format: ``VDNDDPG("MlpPolicy", env, **preset)`` is the model build_model builds from that preset."""
    from stable_baselines3.common.env_util import make_vec_env

    from env import MultiAeBSJointEnv
    from sb3_hcmix import QMIXDDPG, VDNDDPG
    from sb3_hcmix.presets import available_tuned_presets

    if source == "tuned" and algo not in available_tuned_presets():
        pytest.skip(f"no tuned preset shipped for {algo}")
    preset = resolve_preset(algo, source)
    cls = {"hcmix": HCMIXDDPG, "qmix": QMIXDDPG, "vdn": VDNDDPG}[algo]
    env = make_vec_env(MultiAeBSJointEnv, n_envs=1, seed=0, env_kwargs={"config": TINY})
    direct = cls("MlpPolicy", env, seed=0, device="cpu", **preset)
    built = build_model(algo, TINY, preset, seed=0, device="cpu")
    assert type(built) is cls
    for attr in ("tau", "gamma", "batch_size", "buffer_size", "learning_starts", "epsilon",
                 "action_noise_sigma", "max_grad_norm", "gradient_steps", "train_freq"):
        assert getattr(built, attr) == getattr(direct, attr), attr
    for progress_remaining in (1.0, 0.5):  # a lin_ rate is a schedule object: compare its values
        assert built.lr_schedule(progress_remaining) == direct.lr_schedule(progress_remaining)
    assert built.policy_kwargs == direct.policy_kwargs
    for a, b in zip(built.policy.parameters(), direct.policy.parameters(), strict=True):
        assert a.shape == b.shape and bool((a == b).all())  # same seed, same networks


def test_earlier_spellings_are_read_and_two_spellings_of_one_key_are_refused() -> None:
    from sb3_hcmix.presets import normalize_preset

    old = {"learning_rate": 1e-3, "noise_std": 0.2, "net_arch": [32, 32], "policy_kwargs": {"n_critics": 2}}
    new = normalize_preset(old)
    assert new == {"learning_rate": 1e-3, "action_noise_sigma": 0.2,
                   "policy_kwargs": {"n_critics": 2, "net_arch": [32, 32]}}
    model = build_model("ddpg", TINY, {"noise_std": 0.3, "net_arch": [16]}, seed=0, device="cpu")
    assert float(model.action_noise._sigma[0]) == 0.3 and model.policy.actor.net_arch == [16]
    with pytest.raises(ValueError, match="noise_std=0.2 and action_noise_sigma=0.1"):
        normalize_preset({"noise_std": 0.2, "action_noise_sigma": 0.1})
    with pytest.raises(ValueError, match="net_arch"):
        normalize_preset({"net_arch": [8], "policy_kwargs": {"net_arch": [16]}})


def test_a_model_saved_by_the_earlier_build_model_loads(tmp_path) -> None:
    """build_model used to build QMIX/VDN-DDPG as HCMIXDDPG(mixer=...); it now builds QMIXDDPG / VDNDDPG. Files of
    either kind load with load_model and predict the same actions."""
    import numpy as np
    from stable_baselines3.common.env_util import make_vec_env

    from env import MultiAeBSJointEnv
    from experiments.algorithms import load_model

    env = make_vec_env(MultiAeBSJointEnv, n_envs=1, seed=0, env_kwargs={"config": TINY})
    old = HCMIXDDPG("MlpPolicy", env, mixer="qmix", learning_starts=5, batch_size=8, seed=0, device="cpu")
    old.learn(20)
    old.save(tmp_path / "old")
    new = build_model("qmix", TINY, {"learning_starts": 5, "batch_size": 8}, seed=0, device="cpu")
    new.save(tmp_path / "new")
    obs = np.random.default_rng(0).uniform(-1, 1, (4, *env.observation_space.shape)).astype(np.float32)
    for name, model in (("old", old), ("new", new)):
        loaded = load_model("qmix", str(tmp_path / name), device="cpu")
        assert loaded.policy_kwargs["mixer"] == "qmix"
        assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("algo", ["hcmix", "ddpg", "iddpg"])
def test_a_lin_learning_rate_decays_linearly_to_zero_over_learn(algo: str, tmp_path) -> None:
    """rl-baselines3-zoo's ``"lin_<rate>"``: the rate at the start of learn(), half of it half-way, 0 at the end."""
    hp = {**resolve_preset(algo), "learning_rate": "lin_2e-3"}
    model = build_model(algo, TINY, hp, seed=0, device="cpu")
    assert model.lr_schedule(1.0) == pytest.approx(2e-3)
    assert model.lr_schedule(0.5) == pytest.approx(1e-3)
    assert model.lr_schedule(0.0) == pytest.approx(0.0)
    if algo == "hcmix":  # the class takes the preset's spelling too, so that a preset is its keyword arguments
        from stable_baselines3.common.env_util import make_vec_env

        from env import MultiAeBSJointEnv

        env = make_vec_env(MultiAeBSJointEnv, n_envs=1, seed=0, env_kwargs={"config": TINY})
        direct = HCMIXDDPG("MlpPolicy", env, learning_rate="lin_2e-3", learning_starts=5, batch_size=4, device="cpu")
        direct.learn(20)  # SB3 sets the optimizers' rate from the schedule at each train call
        rate = direct.actor.optimizer.param_groups[0]["lr"]
        assert rate == pytest.approx(direct.lr_schedule(direct._current_progress_remaining))
        assert rate < 0.1 * 2e-3  # decayed: the last update is in the last tenth of the run
        direct.save(tmp_path / "lin.zip")  # the schedule is saved with the model
        assert HCMIXDDPG.load(tmp_path / "lin.zip", device="cpu").lr_schedule(0.5) == pytest.approx(1e-3)


@pytest.mark.parametrize("bad", ["lin_", "lin_fast", "lin_-1e-3", "lin_0", "lin_nan", "lin_inf"])
def test_a_bad_lin_learning_rate_is_refused_naming_the_key(bad: str) -> None:
    from experiments.algorithms import check_hyperparams

    with pytest.raises(ValueError, match=f"learning_rate='{bad}'.*'lin_<value>'"):
        check_hyperparams("vdn", TINY, {"learning_rate": bad})
    with pytest.raises(ValueError, match="learning_rate"):
        build_model("ddpg", TINY, {"learning_rate": bad})
