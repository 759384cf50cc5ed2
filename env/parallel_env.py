"""PettingZoo ParallelEnv front end: each AeBS is an agent (docs/MODEL.md §6, §8)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from env.config import AeBSConfig
from env.rendering import DeploymentRenderer
from env.simulator import AeBSSimulator, reset_ue_layout, validate_actions

RENDER_MODES = ("human", "rgb_array")


def check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
    return render_mode


class MultiAeBSParallelEnv(ParallelEnv):
    """M aerial base stations maximising the shared system energy efficiency.

    Agents ``"aebs_0" … "aebs_{M-1}"``; observation of agent m: its own (x, y) / area, then the (x, y) / area of each
    other AeBS within ``obs_range_m`` in ascending index order, (0, 0) when out of range; action in [-1, 1]^2
    scaled to (Δx, Δy) = max_step_m · a (finite values outside [-1, 1] are clipped; NaN/inf raise ``ValueError``).
    All agents get the same reward: EE in Mbit/J minus the collision (and optional boundary) penalty; with
    ``agent_reward="difference"`` each gets its marginal contribution to the objective instead (``env.credit``), minus
    the same penalties, and its own ``marginal_contribution_mbit_per_j`` in its info.
    Episodes are truncated after ``max_steps`` and never terminate. ``reset(options={"ue_xy": array})`` deploys
    over a given (n_ues, 2) UE layout in m for that episode (checked: ``ValueError``), as in the joint env.

    Args:
        config: scenario parameters (default: :class:`AeBSConfig` defaults).
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
    """

    metadata = {"render_modes": list(RENDER_MODES), "name": "multi_aebs_v0", "is_parallelizable": True, "render_fps": 10}

    def __init__(self, config: AeBSConfig | None = None, render_mode: str | None = None) -> None:
        self.config = AeBSConfig() if config is None else config
        self.render_mode = check_render_mode(render_mode)
        self.sim = AeBSSimulator(self.config)
        cfg = self.config
        self.possible_agents = [f"aebs_{i}" for i in range(cfg.n_aebs)]
        self.agents: list[str] = []
        obs_space = spaces.Box(*self.sim.agent_observation_bounds(), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, np.inf, shape=(cfg.state_dim,), dtype=np.float32)
        self._np_random, self._np_random_seed = seeding.np_random(None)
        self._renderer: DeploymentRenderer | None = None

    # PettingZoo looks these up per agent; the spaces are shared objects, so this is free.
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ state of the simulation (docs/MODEL.md §8)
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

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        ue_xy = reset_ue_layout(self.config, options)  # checked before anything changes
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        self.sim.reset(self._np_random, ue_xy)
        self.agents = list(self.possible_agents)
        if self._renderer is not None:
            self._renderer.reset()
        obs = self.sim.observations()
        info = self.sim.info()
        if self.render_mode == "human":
            self.render()
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.possible_agents]
        if missing or unknown:
            raise ValueError(f"actions must have one entry per agent: missing {missing}, unknown {unknown}")
        outcome = self.sim.step(validate_actions(self._joint_action(actions), self.config.n_aebs))
        obs = self.sim.observations()
        info = self.sim.info(outcome)
        truncated = self.sim.truncated
        agents = self.agents
        observations = {a: obs[i] for i, a in enumerate(agents)}
        terminations = {a: False for a in agents}
        truncations = {a: truncated for a in agents}
        infos = {a: dict(info) for a in agents}
        if outcome.agent_reward is None:
            rewards = {a: outcome.reward for a in agents}
        else:  # agent_reward="difference": each agent its own contribution, and its own entry of the info
            rewards = {a: float(r) for a, r in zip(agents, outcome.agent_reward.tolist(), strict=True)}
            for a, value in zip(agents, info["marginal_contribution_mbit_per_j"], strict=True):
                infos[a]["marginal_contribution_mbit_per_j"] = value
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _joint_action(self, actions: dict[str, Any]) -> np.ndarray:
        """(M, 2) array from one action of 2 numbers per agent (any shape of size 2), in agent order."""
        n = len(self.agents)
        try:  # one call for the usual case: every action an array of shape (2,)
            joint = np.array([actions[a] for a in self.agents])  # no dtype: validate_actions refuses complex
        except (TypeError, ValueError):
            joint = None
        if joint is not None and joint.shape == (n, 2):
            return joint
        bad = {a: np.shape(actions[a]) for a in self.agents if np.size(actions[a]) != 2}
        if bad:
            raise ValueError(f"each action must have shape (2,), got {bad}")
        return np.stack([np.asarray(actions[a]).reshape(2) for a in self.agents])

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
