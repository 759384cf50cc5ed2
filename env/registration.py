"""Gymnasium registration of ``MultiAeBS-v0``, done by ``import env``.

Gymnasium >= 1.0 loads no plugin entry points, so in a fresh interpreter use ``gymnasium.make("env:MultiAeBS-v0")``
(Gymnasium imports ``env`` first, which registers the id), or ``import env`` before ``gymnasium.make("MultiAeBS-v0")``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

ENV_ID = "MultiAeBS-v0"


def make_joint_env(config: Any = None, render_mode: str | None = None, **config_kwargs: Any):
    """Build :class:`env.MultiAeBSJointEnv` from an ``AeBSConfig`` or from its fields as keyword arguments."""
    from env.config import AeBSConfig
    from env.joint_env import MultiAeBSJointEnv

    if config is not None and config_kwargs:
        raise ValueError(f"pass either config or AeBSConfig fields, not both (got fields {sorted(config_kwargs)})")
    if config is None:
        config = AeBSConfig(**config_kwargs)
    elif isinstance(config, dict):
        config = AeBSConfig.from_dict(config)
    return MultiAeBSJointEnv(config, render_mode=render_mode)


def register_envs() -> None:
    """Register ``MultiAeBS-v0`` (idempotent). The time limit lives in the env itself (``max_steps``)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="env.registration:make_joint_env", disable_env_checker=False)
