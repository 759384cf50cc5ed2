"""sb3_hcmix.wrappers.ParallelJointEnv: a PettingZoo ParallelEnv as a joint env, on fakes, on the AeBS parallel env and
on mpe2's simple_spread_v4 (an environment nobody here wrote)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from pettingzoo import ParallelEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from sb3_hcmix import HCMIXDDPG, VDNDDPG, JointLayout, get_preset
from sb3_hcmix.wrappers import ParallelJointEnv

REPO = Path(__file__).resolve().parents[1]
FAST = dict(learning_starts=50, batch_size=16, buffer_size=1_000, policy_kwargs=dict(net_arch=[16]))


class FakeParallelEnv(ParallelEnv):
    """Three agents with 2-D observations (the agent index and the step) and 2-D Box actions.

    :param action_spaces: Per-agent action spaces (default Box(0, 1, (2,))).
    :param obs_spaces: Per-agent observation spaces (default Box(-10, 10, (2,))).
    :param rewards: Per-agent rewards of every step.
    :param ends: ``{agent: (step, "terminated" | "truncated")}``: when each agent's episode ends (default: all
        truncate at step 4).
    :param with_state: Declare a ``state_space`` and a ``state()`` of 3 values.
    :param reset_agents: The agents after reset (default: all).
    """

    metadata = {"name": "fake_v0"}

    def __init__(self, action_spaces=None, obs_spaces=None, rewards=(1.0, 2.0, 6.0), ends=None, with_state=True,
                 reset_agents=None):
        self.possible_agents = ["a0", "a1", "a2"]
        self.agents = []
        self._act = action_spaces or {a: spaces.Box(0.0, 1.0, (2,), np.float32) for a in self.possible_agents}
        self._obs = obs_spaces or {a: spaces.Box(-10.0, 10.0, (2,), np.float32) for a in self.possible_agents}
        self._rewards = dict(zip(self.possible_agents, rewards))
        self._ends = ends or {a: (4, "truncated") for a in self.possible_agents}
        self._reset_agents = reset_agents
        if with_state:
            self.state_space = spaces.Box(-100.0, 100.0, (3,), np.float32)
        self.t = 0
        self.last_actions = None

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def _obs_of(self, agent):
        return np.array([self.possible_agents.index(agent), self.t], dtype=np.float32)

    def state(self):
        return np.array([self.t, -self.t, 42.0], dtype=np.float32)

    def reset(self, seed=None, options=None):
        self.t = 0
        self.agents = list(self._reset_agents or self.possible_agents)
        return {a: self._obs_of(a) for a in self.agents}, {a: {"team": 1.5, "own": i} for i, a in enumerate(self.agents)}

    def step(self, actions):
        self.t += 1
        self.last_actions = actions
        agents = list(self.agents)
        term = {a: self._ends[a] == (self.t, "terminated") for a in agents}
        trunc = {a: self._ends[a] == (self.t, "truncated") for a in agents}
        obs = {a: self._obs_of(a) for a in agents}
        infos = {a: {"team": 1.5, "own": i} for i, a in enumerate(agents)}
        self.agents = [a for a in agents if not (term[a] or trunc[a])]
        return obs, {a: self._rewards[a] for a in agents}, term, trunc, infos


# ---------------------------------------------------------------------------------------------- shapes and spaces
def test_joint_spaces_layout_and_observation_with_the_env_state() -> None:
    env = ParallelJointEnv(FakeParallelEnv())
    assert env.joint_layout == JointLayout(n_agents=3, agent_obs_dim=2, agent_action_dim=2, state_dim=3)
    assert env.observation_space.shape == (9,) and env.action_space.shape == (6,)
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, 1, 0, 2, 0, 0, 0, 42])
    assert info["team"] == 1.5 and "own" not in info  # only what every agent reports alike is lifted
    assert info["agent_infos"]["a2"] == {"team": 1.5, "own": 2}
    obs, *_ = env.step(np.zeros(6))
    np.testing.assert_array_equal(obs[-3:], [1, -1, 42])  # state() after the step
    np.testing.assert_array_equal(env.state(), [1, -1, 42])


@pytest.mark.parametrize("state, with_state", [("concat", True), ("env", False)])
def test_state_is_the_concatenated_observations_with_concat_or_without_a_state(state: str, with_state: bool) -> None:
    env = ParallelJointEnv(FakeParallelEnv(with_state=with_state), state=state)
    assert env.state_mode == "concat" and env.joint_layout.state_dim == 6
    obs, _ = env.reset()
    agent_obs, s = env.joint_layout.split_obs(obs)
    np.testing.assert_array_equal(s, agent_obs.reshape(-1))
    np.testing.assert_array_equal(env.observation_space.low, np.full(12, -10.0, np.float32))


def test_actions_are_rescaled_to_each_agents_bounds() -> None:
    boxes = {
        "a0": spaces.Box(0.0, 1.0, (2,), np.float32),
        "a1": spaces.Box(np.array([-2.0, 10.0]), np.array([2.0, 20.0]), dtype=np.float64),
        "a2": spaces.Box(-1.0, 1.0, (2,), np.float32),
    }
    fake = FakeParallelEnv(action_spaces=boxes)
    env = ParallelJointEnv(fake)
    env.reset()
    env.step(np.array([-1.0, 1.0, 0.0, 0.5, 5.0, -7.0]))  # beyond [-1, 1]: clipped, as SB3 clips
    np.testing.assert_allclose(fake.last_actions["a0"], [0.0, 1.0])
    np.testing.assert_allclose(fake.last_actions["a1"], [0.0, 17.5])
    np.testing.assert_allclose(fake.last_actions["a2"], [1.0, -1.0])
    assert fake.last_actions["a0"].dtype == np.float32 and fake.last_actions["a1"].dtype == np.float64
    for bad in (np.zeros(5), np.array([np.nan] + [0.0] * 5), np.zeros(6) + 1j):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


@pytest.mark.parametrize("mode, expected", [("mean", 3.0), ("sum", 9.0)])
def test_reward_aggregation(mode: str, expected: float) -> None:
    env = ParallelJointEnv(FakeParallelEnv(), reward=mode)
    env.reset()
    _, reward, *_ = env.step(np.zeros(6))
    assert reward == expected


def test_a_shared_reward_passes_through_exactly() -> None:
    r = 0.1 + 0.2  # (r + r + r) / 3 != r in floating point
    env = ParallelJointEnv(FakeParallelEnv(rewards=(r, r, r)))
    env.reset()
    assert env.step(np.zeros(6))[1] == r


@pytest.mark.parametrize(
    "ends, terminated, truncated",
    [
        ({a: (2, "truncated") for a in ("a0", "a1", "a2")}, False, True),
        ({a: (2, "terminated") for a in ("a0", "a1", "a2")}, True, False),
        # one real terminal state ends the team's episode as terminated: no bootstrapping past it
        ({"a0": (2, "terminated"), "a1": (2, "truncated"), "a2": (2, "truncated")}, True, False),
    ],
)
def test_terminated_and_truncated_aggregate(ends, terminated: bool, truncated: bool) -> None:
    env = ParallelJointEnv(FakeParallelEnv(ends=ends))
    env.reset()
    assert env.step(np.zeros(6))[2:4] == (False, False)
    assert env.step(np.zeros(6))[2:4] == (terminated, truncated)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6))


# ---------------------------------------------------------------------------------------------- errors
def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"reward must be one of \['mean', 'sum'\], got 'max'"):
        ParallelJointEnv(FakeParallelEnv(), reward="max")
    with pytest.raises(ValueError, match=r"state must be one of \['env', 'concat'\], got 'global'"):
        ParallelJointEnv(FakeParallelEnv(), state="global")
    with pytest.raises(TypeError, match="must be a PettingZoo ParallelEnv"):
        ParallelJointEnv(MultiAeBSJointEnv(AeBSConfig(n_aebs=3, n_ues=20)))


def test_discrete_actions_are_refused() -> None:
    fake = FakeParallelEnv(action_spaces={a: spaces.Discrete(5) for a in ("a0", "a1", "a2")})
    with pytest.raises(TypeError, match="Box action spaces, agent 'a0' has Discrete.*continuous_actions=True"):
        ParallelJointEnv(fake)


def test_heterogeneous_spaces_are_refused() -> None:
    obs = {a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in ("a0", "a1")}
    obs["a2"] = spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(ValueError, match="observation spaces of one shape.*'a2': \\(3,\\)"):
        ParallelJointEnv(FakeParallelEnv(obs_spaces=obs))
    act = {a: spaces.Box(0.0, 1.0, (2,), np.float32) for a in ("a0", "a1")}
    act["a2"] = spaces.Box(0.0, 1.0, (4,), np.float32)
    with pytest.raises(ValueError, match="action spaces of one shape"):
        ParallelJointEnv(FakeParallelEnv(action_spaces=act))
    unbounded = {a: spaces.Box(-np.inf, np.inf, (2,), np.float32) for a in ("a0", "a1", "a2")}
    with pytest.raises(ValueError, match="finite action bounds"):
        ParallelJointEnv(FakeParallelEnv(action_spaces=unbounded))


def test_a_changing_agent_set_is_refused() -> None:
    early = {"a0": (2, "terminated"), "a1": (4, "truncated"), "a2": (4, "truncated")}
    env = ParallelJointEnv(FakeParallelEnv(ends=early))
    env.reset()
    env.step(np.zeros(6))
    with pytest.raises(RuntimeError, match=r"fixed set of agents: \['a0'\] ended their episode while \['a1', 'a2'\]"):
        env.step(np.zeros(6))
    env = ParallelJointEnv(FakeParallelEnv(reset_agents=["a0", "a1"]))
    with pytest.raises(RuntimeError, match="fixed set of agents: after reset"):
        env.reset()


def test_hcmix_refuses_a_raw_parallel_env_with_a_pointer_to_the_adapter() -> None:
    with pytest.raises(TypeError, match="wrap a PettingZoo ParallelEnv in sb3_hcmix.wrappers.ParallelJointEnv"):
        HCMIXDDPG("MlpPolicy", FakeParallelEnv())


# ---------------------------------------------------------------------------------------------- the AeBS parallel env
def test_adapted_aebs_parallel_env_gives_exactly_the_joint_envs_transitions() -> None:
    cfg = AeBSConfig(n_aebs=3, n_ues=20, max_steps=6)
    adapted, joint = ParallelJointEnv(MultiAeBSParallelEnv(cfg)), MultiAeBSJointEnv(cfg)
    assert adapted.observation_space == joint.observation_space and adapted.action_space == joint.action_space
    assert adapted.joint_layout == JointLayout.from_dict(joint.joint_layout)
    obs_a, info_a = adapted.reset(seed=3)
    obs_j, info_j = joint.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_j)
    assert {k: info_a[k] for k in info_j} == info_j
    rng = np.random.default_rng(0)
    for _ in range(cfg.max_steps):
        action = rng.uniform(-1.2, 1.2, 6).astype(np.float32)
        out_a, out_j = adapted.step(action), joint.step(action)
        np.testing.assert_array_equal(out_a[0], out_j[0])
        assert out_a[1:4] == out_j[1:4]
        assert {k: out_a[4][k] for k in out_j[4]} == out_j[4]
    assert out_j[3] is True


def test_adapted_aebs_env_passes_the_checkers() -> None:
    env = ParallelJointEnv(MultiAeBSParallelEnv(AeBSConfig(n_aebs=3, n_ues=20, max_steps=5)))
    check_env(env, skip_render_check=True)
    sb3_check_env(env)


# ---------------------------------------------------------------------------------------------- mpe2 simple_spread_v4
def make_spread(**kwargs) -> ParallelJointEnv:
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4", reason="mpe2 is a test extra (Python >= 3.11)")
    return ParallelJointEnv(simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25), **kwargs)


def test_simple_spread_layout_and_checkers() -> None:
    env = make_spread()
    # 3 agents, 18 observation values and 5 actions in [0, 1] each; the state is the env's state() (54 values)
    assert env.joint_layout == JointLayout(n_agents=3, agent_obs_dim=18, agent_action_dim=5, state_dim=54)
    assert env.state_mode == "env"
    check_env(env, skip_render_check=True)
    sb3_check_env(env)
    actions = env.agent_actions(np.concatenate([np.full(5, -1.0), np.zeros(5), np.ones(5)]))
    np.testing.assert_allclose(actions["agent_0"], 0.0)
    np.testing.assert_allclose(actions["agent_1"], 0.5)
    np.testing.assert_allclose(actions["agent_2"], 1.0)
    obs, _ = env.reset(seed=0)
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        steps, done = steps + 1, terminated or truncated
        assert np.isfinite(reward) and obs.shape == (108,)
    assert steps == 25 and truncated and not terminated  # the 25-cycle limit is a truncation


def test_simple_spread_sum_reward_is_three_times_the_mean() -> None:
    mean_env, sum_env = make_spread(reward="mean"), make_spread(reward="sum")
    mean_env.reset(seed=1)
    sum_env.reset(seed=1)
    action = np.linspace(-1, 1, 15)
    r_mean, r_sum = mean_env.step(action)[1], sum_env.step(action)[1]
    assert r_sum == pytest.approx(3 * r_mean) and r_mean < 0


@pytest.mark.parametrize("cls", [HCMIXDDPG, VDNDDPG])
def test_short_learn_on_simple_spread(cls) -> None:
    env = make_spread()
    model = cls("MlpPolicy", env, seed=0, **FAST).learn(150)
    assert model.num_timesteps == 150 and model.joint_layout == env.joint_layout
    assert model.replay_buffer.timeouts[24, 0] == 1  # the 25-cycle limit bootstraps
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (15,) and np.all(np.abs(action) <= 1)


def _spread_return(env: ParallelJointEnv, policy, n_episodes: int = 10) -> float:
    """Mean per-agent return of ``policy(obs)`` on episodes reset with seeds 1000, 1001, ... (never trained on)."""
    returns = []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=1_000 + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.parametrize(("cls", "steps"), [(VDNDDPG, 4_000), (HCMIXDDPG, 8_000)])
def test_the_mpe_preset_learns_to_beat_the_zero_action_on_a_tiny_simple_spread(cls, steps: int) -> None:
    """Regression for "Learners that do not collapse" (docs/ALGORITHMS.md): 2 agents, a few thousand steps of the
    ``mpe`` preset with a faster rate and target and smaller networks (a tiny configuration; ~17 s and ~38 s of CPU).
    The learned deterministic policy must beat doing nothing (the zero action, -20.3 here) on 10 held-out episodes by
    1 per agent, on the same episodes (measured with the preset of hypothesis 6: VDN-DDPG -17.9 at 4,000 steps,
    HCMIX-DDPG -17.1 at 8,000)."""
    simple_spread_v4 = pytest.importorskip("mpe2.simple_spread_v4", reason="mpe2 is a test extra (Python >= 3.11)")

    def make() -> ParallelJointEnv:
        return ParallelJointEnv(simple_spread_v4.parallel_env(N=2, local_ratio=0.5, max_cycles=25,
                                                              continuous_actions=True))

    preset = get_preset("mpe")
    hyper = {**preset, "tau": 0.01, "learning_rate": 3e-3, "learning_starts": 500, "batch_size": 64,
             "policy_kwargs": {**preset["policy_kwargs"], "net_arch": [32, 32]}}
    model = cls("MlpPolicy", make(), seed=0, **hyper).learn(steps)
    env = make()
    zero = _spread_return(env, lambda obs: np.zeros(env.action_space.shape))
    learned = _spread_return(env, lambda obs: model.predict(obs, deterministic=True)[0])
    assert learned > zero + 1.0, (learned, zero)


@pytest.mark.slow
def test_vdn_beats_random_and_zero_actions_on_simple_spread() -> None:
    """examples/simple_spread.py's protocol, 2 seeds x 4,000 steps with SB3's tau 0.005 (~35 s): measured -21.48 and
    -21.64 against random -24.45 and zero action -24.55 (docs/DESIGN.md); the mean must beat both by 1."""
    import importlib.util

    pytest.importorskip("mpe2", reason="mpe2 is a test extra (Python >= 3.11)")
    spec = importlib.util.spec_from_file_location("simple_spread", REPO / "examples" / "simple_spread.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    env = example.make_env()
    n = env.action_space.shape[0]
    rng = np.random.default_rng(0)
    random_ret = example.episode_returns(lambda obs, rng: rng.uniform(-1.0, 1.0, n), env, rng).mean()
    zero_ret = example.episode_returns(lambda obs, rng: np.zeros(n), env, rng).mean()
    learned = []
    for seed in (0, 2):
        model = example.build("vdn", example.make_env(), seed, {"tau": 0.005}).learn(4_000)
        learned.append(example.episode_returns(lambda obs, rng, m=model: m.predict(obs, deterministic=True)[0], env,
                                               rng).mean())
    assert np.mean(learned) > max(random_ret, zero_ret) + 1.0, (learned, random_ret, zero_ret)
