"""How the joint (single-agent) env packs the per-agent observations, the global state and the actions.

This is the contract between :class:`env.MultiAeBSJointEnv` and the factored learners in ``sb3_hcmix``:
the joint observation is ``[o_0, ..., o_{n-1}, s]`` flattened, the joint action ``[a_0, ..., a_{n-1}]``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class JointLayout:
    """Sizes of the blocks of a joint observation / action vector."""

    n_agents: int
    agent_obs_dim: int
    agent_action_dim: int
    state_dim: int

    def __post_init__(self) -> None:
        for name in ("n_agents", "agent_obs_dim", "agent_action_dim", "state_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")

    @property
    def obs_dim(self) -> int:
        """Length of the joint observation: n * agent_obs_dim + state_dim."""
        return self.n_agents * self.agent_obs_dim + self.state_dim

    @property
    def action_dim(self) -> int:
        """Length of the joint action: n * agent_action_dim."""
        return self.n_agents * self.agent_action_dim

    def split_obs(self, obs: Any) -> tuple[Any, Any]:
        """(..., obs_dim) -> agent observations (..., n, agent_obs_dim) and state (..., state_dim).

        Works on numpy arrays and torch tensors alike (only slicing and reshape).
        """
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs must have last dimension {self.obs_dim}, got shape {tuple(obs.shape)}")
        split = self.n_agents * self.agent_obs_dim
        agent_obs = obs[..., :split].reshape(*obs.shape[:-1], self.n_agents, self.agent_obs_dim)
        return agent_obs, obs[..., split:]

    def split_actions(self, actions: Any) -> Any:
        """(..., action_dim) -> (..., n, agent_action_dim)."""
        if actions.shape[-1] != self.action_dim:
            raise ValueError(f"actions must have last dimension {self.action_dim}, got shape {tuple(actions.shape)}")
        return actions.reshape(*actions.shape[:-1], self.n_agents, self.agent_action_dim)

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, int]) -> JointLayout:
        return cls(**data)
