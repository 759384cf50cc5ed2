"""Adapters that turn multi-agent envs into the joint envs HCMIX/QMIX/VDN-DDPG train on.

:class:`ParallelJointEnv` turns a PettingZoo ``ParallelEnv`` with a fixed set of agents and Box observation and
action spaces of one shape into one Gymnasium env that exposes ``joint_layout``:

- observation: ``[o_0, ..., o_{n-1}, s]`` flattened (float32), agents in ``possible_agents`` order, with the global
  state ``s`` from the env's ``state()`` (``state="env"``, when the env declares a ``state_space``) or the
  concatenated observations (``state="concat"``, and the fallback of ``"env"`` for an env without a state);
- action: ``[a_0, ..., a_{n-1}]`` in [-1, 1]^(n * action_dim), each agent's block rescaled affinely to that agent's
  own Box bounds (finite values outside [-1, 1] are clipped; NaN/inf raise ``ValueError``);
- reward: the mean (``reward="mean"``) or the sum (``reward="sum"``) of the agents' rewards; a reward shared by all
  agents passes through unchanged with ``"mean"``;
- ``terminated`` when every agent's episode has ended and at least one of them terminated (a real terminal state:
  no bootstrapping past it), ``truncated`` when every agent's episode has ended by truncation only;
- ``info``: the keys every agent reports with the same scalar value (e.g. a team metric), plus ``"agent_infos"``,
  the per-agent dicts.

A set of agents that changes (an agent that ends its episode while others go on, or an agent that appears) is an
error, as are Discrete (or other non-Box) spaces and agents with observations or actions of different shapes.

Example (mpe2's ``simple_spread_v4`` with continuous actions)::

    from mpe2 import simple_spread_v4
    from sb3_hcmix import HCMIXDDPG
    from sb3_hcmix.wrappers import ParallelJointEnv

    env = ParallelJointEnv(simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25))
    model = HCMIXDDPG("MlpPolicy", env).learn(10_000)
"""

from __future__ import annotations

import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_hcmix.layout import JointLayout

#: Accepted values of ``reward``.
REWARD_MODES: tuple[str, ...] = ("mean", "sum")
#: Accepted values of ``state``.
STATE_MODES: tuple[str, ...] = ("env", "concat")


def _checked_agents(parallel_env: Any) -> list[Any]:
    """The agents of a PettingZoo ParallelEnv (TypeError for an AEC env or another object, naming the fix)."""
    if hasattr(parallel_env, "agent_selection"):
        raise TypeError(
            f"ParallelJointEnv needs a PettingZoo ParallelEnv, got the AEC env {type(parallel_env).__name__}: "
            "convert it with pettingzoo.utils.conversions.aec_to_parallel"
        )
    missing = [name for name in ("possible_agents", "reset", "step", "observation_space", "action_space")
               if not hasattr(parallel_env, name)]
    if missing or not callable(getattr(parallel_env, "action_space", None)):
        raise TypeError(
            f"parallel_env must be a PettingZoo ParallelEnv (possible_agents, reset, step, observation_space(agent),"
            f" action_space(agent)), got {type(parallel_env).__name__}"
            + (f" without {missing}" if missing else "")
        )
    agents = list(parallel_env.possible_agents)
    if not agents:
        raise ValueError(f"parallel_env has no agents (possible_agents={parallel_env.possible_agents!r})")
    return agents


def _agent_boxes(parallel_env: Any, agents: list[Any]) -> tuple[list[spaces.Box], list[spaces.Box]]:
    """The agents' observation and action Boxes, each list of one shape (homogeneous agents)."""
    obs_spaces = [_agent_box(parallel_env.observation_space(a), a, "observation") for a in agents]
    act_spaces = [_agent_box(parallel_env.action_space(a), a, "action") for a in agents]
    for what, boxes in (("observation", obs_spaces), ("action", act_spaces)):
        shapes = {a: b.shape for a, b in zip(agents, boxes)}
        if len(set(shapes.values())) > 1:
            raise ValueError(
                f"ParallelJointEnv needs agents with {what} spaces of one shape (heterogeneous agents are not "
                f"supported), got {shapes}"
            )
    return obs_spaces, act_spaces


def _state_bounds(state_space: Any, obs_low: list[np.ndarray], obs_high: list[np.ndarray]) -> tuple[list, list]:
    """Bounds of the global state: the env's Box ``state_space``, or (None) the concatenated observations'."""
    if state_space is None:
        return obs_low, obs_high
    if not isinstance(state_space, spaces.Box):
        raise TypeError(f"ParallelJointEnv needs a Box state_space for state='env', got {state_space} "
                        "(pass state='concat' to use the concatenated observations)")
    return [state_space.low.reshape(-1)], [state_space.high.reshape(-1)]


def _agent_box(space: Any, agent: Any, what: str) -> spaces.Box:
    """The agent's Box space, or a clear TypeError."""
    if isinstance(space, spaces.Box):
        return space
    hint = ""
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        hint = (
            " (HCMIX/QMIX/VDN-DDPG are continuous-action learners: Discrete actions are not supported; many envs "
            "have a continuous variant, e.g. mpe2's continuous_actions=True)"
        )
    raise TypeError(f"ParallelJointEnv needs Box {what} spaces, agent {agent!r} has {space}{hint}")


def _shared_info(infos: dict[Any, dict[str, Any]], agents: list[Any]) -> dict[str, Any]:
    """The info keys that every agent reports with the same scalar value (number, bool or str)."""
    if not agents:
        return {}
    dicts = [infos.get(a) or {} for a in agents]
    shared: dict[str, Any] = {}
    for key, value in dicts[0].items():
        if not isinstance(value, (numbers.Number, str, np.generic)) or isinstance(value, complex):
            continue
        if all(key in d and type(d[key]) is type(value) and d[key] == value for d in dicts[1:]):
            shared[key] = value
    return shared


class ParallelJointEnv(gym.Env):
    """A PettingZoo ``ParallelEnv`` as one Gymnasium env with a :class:`sb3_hcmix.JointLayout` (see module doc).

    :param parallel_env: A PettingZoo ``ParallelEnv`` (AEC envs: convert with
        ``pettingzoo.utils.conversions.aec_to_parallel`` first) with a fixed set of agents, Box observation spaces
        of one shape and Box action spaces of one shape with finite bounds.
    :param reward: How the agents' rewards make the team reward: ``"mean"`` or ``"sum"``.
    :param state: The global state of the joint observation: ``"env"`` (the env's ``state()``, when it declares a
        ``state_space``; otherwise the concatenated observations) or ``"concat"`` (always the concatenated
        observations).
    :raises TypeError: For an env that is not a ParallelEnv or has non-Box spaces.
    :raises ValueError: For an unknown ``reward`` / ``state``, agents with spaces of different shapes, infinite
        action bounds, or an env without agents.
    """

    def __init__(self, parallel_env: Any, reward: str = "mean", state: str = "env") -> None:
        super().__init__()
        if not isinstance(reward, str) or reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {list(REWARD_MODES)}, got {reward!r}")
        if not isinstance(state, str) or state not in STATE_MODES:
            raise ValueError(f"state must be one of {list(STATE_MODES)}, got {state!r}")
        agents = _checked_agents(parallel_env)
        self.parallel_env = parallel_env
        self.reward_mode = reward
        self.possible_agents = agents
        obs_spaces, act_spaces = _agent_boxes(parallel_env, agents)
        low = np.stack([b.low.reshape(-1) for b in act_spaces]).astype(np.float64)
        high = np.stack([b.high.reshape(-1) for b in act_spaces]).astype(np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(f"ParallelJointEnv needs finite action bounds to rescale [-1, 1] to, got {act_spaces[0]}")
        self._action_center = (high + low) / 2.0
        self._action_scale = (high - low) / 2.0
        self._rescale = not (np.all(low == -1.0) and np.all(high == 1.0))  # [-1, 1] passes through bit for bit
        self._action_shape = act_spaces[0].shape
        self._action_dtypes = [b.dtype for b in act_spaces]
        n = len(agents)
        obs_dim = int(np.prod(obs_spaces[0].shape))
        act_dim = int(np.prod(self._action_shape))

        state_space = getattr(parallel_env, "state_space", None) if state == "env" else None
        self.state_mode = "env" if state_space is not None else "concat"
        obs_low = [b.low.reshape(-1) for b in obs_spaces]
        obs_high = [b.high.reshape(-1) for b in obs_spaces]
        state_low, state_high = _state_bounds(state_space, obs_low, obs_high)
        state_dim = self._state_dim = int(sum(x.size for x in state_low))
        self.joint_layout = JointLayout(n_agents=n, agent_obs_dim=obs_dim, agent_action_dim=act_dim, state_dim=state_dim)
        self.observation_space = spaces.Box(
            np.concatenate([*obs_low, *state_low]).astype(np.float32),
            np.concatenate([*obs_high, *state_high]).astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n * act_dim,), dtype=np.float32)
        self.metadata = dict(getattr(parallel_env, "metadata", {}) or {})
        self.render_mode = getattr(parallel_env, "render_mode", None)
        self._running = False

    # ------------------------------------------------------------------ helpers
    def _check_agents(self, present: Any, where: str) -> None:
        if set(present) != set(self.possible_agents):
            raise RuntimeError(
                f"ParallelJointEnv needs a fixed set of agents: {where} the env has {sorted(map(str, present))}, "
                f"expected {sorted(map(str, self.possible_agents))}"
            )

    def _joint_observation(self, observations: dict[Any, Any]) -> np.ndarray:
        self._check_agents(observations, "at this step")
        parts = [np.asarray(observations[a], dtype=np.float32).reshape(-1) for a in self.possible_agents]
        if self.state_mode == "env":
            state = np.asarray(self.parallel_env.state(), dtype=np.float32).reshape(-1)
            if state.shape != (self._state_dim,):
                raise RuntimeError(f"the env's state() has {state.size} values, its state_space {self._state_dim}")
            parts.append(state)
        else:
            parts.extend(parts[: self.joint_layout.n_agents])
        return np.concatenate(parts)

    def _info(self, infos: dict[Any, Any] | None) -> dict[str, Any]:
        # copies: an env may hand out the same dicts every step (mpe2 does), users keep what they get
        infos = {a: dict(v) if isinstance(v, dict) else v for a, v in (infos or {}).items()}
        info = _shared_info(infos, self.possible_agents)
        info["agent_infos"] = infos
        return info

    def agent_actions(self, action: Any) -> dict[Any, np.ndarray]:
        """The per-agent actions (in each agent's bounds and dtype) that a joint action in [-1, 1] stands for.

        :param action: Joint action, ``n_agents * action_dim`` numbers (any shape of that size).
        :return: ``{agent: action}`` in ``possible_agents`` order.
        :raises ValueError: On a wrong size, a complex value, NaN or inf.
        """
        arr = np.asarray(action)
        if np.iscomplexobj(arr):
            raise ValueError(f"action must be real, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if arr.size != self.joint_layout.action_dim:
            raise ValueError(f"action must have {self.joint_layout.action_dim} values, got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"action must be finite, got {arr.reshape(-1).tolist()}")
        arr = np.clip(arr.reshape(self.joint_layout.n_agents, -1), -1.0, 1.0)
        if self._rescale:
            arr = self._action_center + self._action_scale * arr
        return {
            a: arr[i].reshape(self._action_shape).astype(self._action_dtypes[i])
            for i, a in enumerate(self.possible_agents)
        }

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        observations, infos = self.parallel_env.reset(seed=seed, options=options)
        self._check_agents(getattr(self.parallel_env, "agents", observations), "after reset")
        self._running = True
        return self._joint_observation(observations), self._info(infos)

    def step(self, action: Any):
        if not self._running:
            raise RuntimeError("step() called on a finished (or not started) episode: call reset() first")
        actions = self.agent_actions(action)
        observations, rewards, terminations, truncations, infos = self.parallel_env.step(actions)
        self._check_agents(rewards, "in this step's rewards")
        ended = {a: bool(terminations.get(a, False)) or bool(truncations.get(a, False)) for a in self.possible_agents}
        if any(ended.values()) and not all(ended.values()):
            raise RuntimeError(
                "ParallelJointEnv needs a fixed set of agents: "
                f"{sorted(str(a) for a, e in ended.items() if e)} ended their episode while "
                f"{sorted(str(a) for a, e in ended.items() if not e)} go on"
            )
        terminated = any(bool(terminations.get(a, False)) for a in self.possible_agents)
        truncated = all(ended.values()) and not terminated
        if not all(ended.values()):
            self._check_agents(getattr(self.parallel_env, "agents", observations), "after this step")
        values = np.array([float(rewards[a]) for a in self.possible_agents])
        if self.reward_mode == "sum":
            reward = float(values.sum())
        else:  # a shared team reward passes through exactly
            reward = float(values[0]) if np.all(values == values[0]) else float(values.mean())
        self._running = not (terminated or truncated)
        return self._joint_observation(observations), reward, terminated, truncated, self._info(infos)

    def state(self) -> np.ndarray:
        """The global state block of the joint observation (the env's ``state()`` or the concatenated observations
        of the last step; only for ``state="env"``)."""
        if self.state_mode != "env":
            raise AttributeError("state() is only available with state='env' on an env with a state_space")
        return np.asarray(self.parallel_env.state(), dtype=np.float32).reshape(-1)

    def render(self):
        return self.parallel_env.render()

    def close(self) -> None:
        self.parallel_env.close()
