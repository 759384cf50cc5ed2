"""Gymnasium front end: the same simulation as one agent with the joint observation and action (docs/MODEL.md §8)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from env.config import AeBSConfig
from env.parallel_env import RENDER_MODES, check_render_mode
from env.rendering import DeploymentRenderer
from env.simulator import AeBSSimulator, agent_observation_bounds, reset_ue_layout, validate_actions


def joint_spaces(config: AeBSConfig) -> tuple[spaces.Box, spaces.Box]:
    """(observation space, action space) of the joint env of ``config`` (also those of each copy of a batched one)."""
    agent_low, agent_high = agent_observation_bounds(config)
    # P_m / P_mean in the state is unbounded above.
    low = np.concatenate([np.tile(agent_low, config.n_aebs), np.zeros(config.state_dim)]).astype(np.float32)
    high = np.concatenate([np.tile(agent_high, config.n_aebs), np.full(config.state_dim, np.inf)]).astype(np.float32)
    return (spaces.Box(low, high, dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(2 * config.n_aebs,), dtype=np.float32))


def joint_layout(config: AeBSConfig) -> dict[str, int]:
    """The four sizes of ``sb3_hcmix.JointLayout`` for the joint observation of ``config`` (a fresh dict)."""
    return {"n_agents": config.n_aebs, "agent_obs_dim": config.agent_obs_dim, "agent_action_dim": 2,
            "state_dim": config.state_dim}


class MultiAeBSJointEnv(gym.Env):
    """All M AeBSs as one Gymnasium agent.

    Observation: ``[o_0, …, o_{M-1}, s]`` flattened (float32), the per-agent observations of
    :class:`~env.MultiAeBSParallelEnv` followed by the global state; :attr:`joint_layout` says how to split it
    (a plain dict of the four sizes, the contract of ``sb3_hcmix.JointLayout``: this package never imports the plugin).
    Action: ``[a_0x, a_0y, a_1x, …]`` in [-1, 1]^(2M); finite values outside are clipped, NaN/inf raise ``ValueError``.
    Reward: the shared team reward. ``info`` carries the same keys as the parallel env's per-agent infos.
    Episodes are truncated after ``max_steps`` and never terminate; stepping a finished episode raises
    ``RuntimeError`` (call ``reset()``). ``reset(options={"ue_xy": array})`` deploys over a given (n_ues, 2) UE
    layout in m for that episode (shape, finiteness and the area are checked: ``ValueError``); the initial positions
    and powers of a seed are the same with or without it.

    Args:
        config: scenario parameters (default: :class:`AeBSConfig` defaults).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, config: AeBSConfig | None = None, render_mode: str | None = None) -> None:
        super().__init__()
        self.config = AeBSConfig() if config is None else config
        if not isinstance(self.config, AeBSConfig):
            raise TypeError(f"config must be an AeBSConfig, got {type(self.config).__name__}")
        self.render_mode = check_render_mode(render_mode)
        self.sim = AeBSSimulator(self.config)
        self.observation_space, self.action_space = joint_spaces(self.config)
        self._renderer: DeploymentRenderer | None = None

    @property
    def joint_layout(self) -> dict[str, int]:
        """How the joint observation and action split (a fresh dict each time: ``n_agents``, ``agent_obs_dim``,
        ``agent_action_dim``, ``state_dim``), read by the factored learners of ``sb3_hcmix``
        (``sb3_hcmix.JointLayout.from_dict(env.joint_layout)`` gives the splitting helpers)."""
        return joint_layout(self.config)

    @property
    def aebs_xy(self) -> np.ndarray:
        return self.sim.aebs_xy

    @property
    def ue_xy(self) -> np.ndarray:
        return self.sim.ue_xy

    @property
    def site_xy(self) -> np.ndarray | None:
        """(M, 2) m: the site each AeBS's site hint points to this episode (None without ``site_hint``)."""
        return self.sim.site_xy

    @property
    def tx_power_w(self) -> np.ndarray:
        return self.sim.tx_power_w

    def state(self) -> np.ndarray:
        return self.sim.state()

    def _observation(self) -> np.ndarray:
        return self.sim.joint_observation()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        ue_xy = reset_ue_layout(self.config, options)  # checked before anything changes
        super().reset(seed=seed)
        self.sim.reset(self.np_random, ue_xy)
        if self._renderer is not None:
            self._renderer.reset()
        if self.render_mode == "human":
            self.render()
        return self._observation(), self.sim.info()

    def step(self, action: Any):
        if self.sim.metrics is None:
            raise RuntimeError("step() called before reset()")
        if self.sim.truncated:  # as the parallel env: a finished episode is not silently extended
            raise RuntimeError("step() called on a finished episode: call reset() first")
        outcome = self.sim.step(validate_actions(action, self.config.n_aebs, name="action"))
        if self.render_mode == "human":
            self.render()
        return self._observation(), outcome.reward, False, self.sim.truncated, self.sim.info(outcome)

    def render(self):
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = DeploymentRenderer(self.config, self.render_mode)
            self._renderer.reset()
        return self._renderer.render(self.sim)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
