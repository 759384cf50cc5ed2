"""How a joint (single-agent) env packs the per-agent observations, the global state and the actions.

This is the contract between a joint multi-agent env and the factored learners of ``sb3_hcmix``: the joint
observation is ``[o_0, ..., o_{n-1}, s]`` flattened, the joint action ``[a_0, ..., a_{n-1}]``. An env announces its
layout with an attribute ``joint_layout`` holding a :class:`JointLayout` or any mapping of its four sizes
(``{"n_agents": ..., "agent_obs_dim": ..., "agent_action_dim": ..., "state_dim": ...}``), so an env package can
expose it without importing this plugin (the AeBS env does: ``env`` never imports ``sb3_hcmix``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

#: The four sizes of a layout, in order.
LAYOUT_FIELDS: tuple[str, ...] = ("n_agents", "agent_obs_dim", "agent_action_dim", "state_dim")


@dataclass(frozen=True)
class JointLayout:
    """Sizes of the blocks of a joint observation / action vector.

    :param n_agents: Number of agents n.
    :param agent_obs_dim: Length of one agent's observation o_i.
    :param agent_action_dim: Length of one agent's action a_i.
    :param state_dim: Length of the global state s (after the n observations in the joint observation).
    """

    n_agents: int
    agent_obs_dim: int
    agent_action_dim: int
    state_dim: int

    def __post_init__(self) -> None:
        for name in LAYOUT_FIELDS:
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
        """The four sizes as a plain dict (what models store in ``policy_kwargs["joint_layout"]``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, int]) -> JointLayout:
        """The layout of a mapping of exactly the four sizes (see :func:`as_joint_layout` for the checks)."""
        return as_joint_layout(data)


def as_joint_layout(value: Any, parameter: str = "joint_layout") -> JointLayout:
    """A :class:`JointLayout` from a layout or a mapping of its four sizes.

    :param value: A :class:`JointLayout` (returned as is) or a mapping with exactly the keys ``n_agents``,
        ``agent_obs_dim``, ``agent_action_dim`` and ``state_dim`` (positive ints).
    :param parameter: Name quoted in error messages.
    :return: The layout.
    :raises TypeError: If ``value`` is neither a layout nor a mapping.
    :raises ValueError: If the mapping misses a size, has unknown keys, or a size is not a positive int.
    """
    if isinstance(value, JointLayout):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(
            f"{parameter} must be a sb3_hcmix.JointLayout or a mapping of {list(LAYOUT_FIELDS)}, "
            f"got {type(value).__name__}: {value!r}"
        )
    keys = set(value)
    missing = [k for k in LAYOUT_FIELDS if k not in keys]
    unknown = sorted(str(k) for k in keys - set(LAYOUT_FIELDS))
    if missing or unknown:
        raise ValueError(
            f"{parameter} must have exactly the keys {list(LAYOUT_FIELDS)}: missing {missing}, unknown {unknown} "
            f"(got {dict(value)!r})"
        )
    try:
        return JointLayout(**{f.name: value[f.name] for f in fields(JointLayout)})
    except ValueError as exc:
        raise ValueError(f"{parameter}: {exc}") from None
