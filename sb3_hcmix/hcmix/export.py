"""Decentralised execution (CTDE): export one agent's actor as a standalone TorchScript module.

The exported file needs only ``torch``: ``torch.jit.load(path)(obs_i)`` (or, for ``method="export"``,
``torch.export.load(path).module()(obs_i)``) maps that agent's own observation
(``agent_obs_dim`` floats, optionally with leading batch dimensions) to its action (``agent_action_dim`` floats in the
env's action bounds, [-1, 1] for the multi-AeBS env) exactly as ``model.predict(joint_obs, deterministic=True)`` does
for that agent's slice.

This module sits below ``hcmix.py`` (which imports it for :meth:`HCMIXDDPG.export_actor`): it reads a model only
through the attributes every HCMIX/QMIX/VDN-DDPG has (``joint_layout``, ``actor.mu``, ``action_space``), typed as
their SB3 base class, so the two never import each other.
"""

from __future__ import annotations

import io
import pathlib

import torch as th
from stable_baselines3 import DDPG
from torch import nn

#: Accepted values of ``export_actor(..., method=...)``.
EXPORT_METHODS: tuple[str, ...] = ("script", "trace", "export")


class AgentActor(nn.Module):
    """One agent's deterministic policy, detached from the joint model.

    :param mu: The agent's network (pre-tanh output), plain Linear/activation layers; with shared actor weights the
        agent id is already folded into its first bias.
    :param low: Lower bounds of this agent's action slice.
    :param high: Upper bounds of this agent's action slice.
    """

    def __init__(self, mu: nn.Sequential, low: th.Tensor, high: th.Tensor) -> None:
        super().__init__()
        self.mu = mu
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """(..., agent_obs_dim) observation -> (..., agent_action_dim) action within [low, high]."""
        scaled = th.tanh(self.mu(obs.to(self.low.dtype)))
        # same rescaling as BasePolicy.unscale_action (identity for [-1, 1] bounds)
        return self.low + 0.5 * (scaled + 1.0) * (self.high - self.low)


def agent_actor(model: DDPG, agent: int = 0) -> AgentActor:
    """A CPU copy of agent ``agent``'s actor as an :class:`AgentActor` (eval mode).

    :param model: A trained HCMIX/QMIX/VDN-DDPG model.
    :param agent: Agent index in [0, n_agents).
    :return: The standalone module.
    :raises ValueError: If ``agent`` is out of range.
    """
    layout = model.joint_layout
    if isinstance(agent, bool) or not isinstance(agent, int) or not 0 <= agent < layout.n_agents:
        raise ValueError(f"agent must be an int in [0, {layout.n_agents}), got {agent!r}")
    mu = model.actor.mu.agent_network(agent)
    dim = layout.agent_action_dim
    low = th.as_tensor(model.action_space.low[agent * dim : (agent + 1) * dim], dtype=th.float32)
    high = th.as_tensor(model.action_space.high[agent * dim : (agent + 1) * dim], dtype=th.float32)
    module = AgentActor(mu, low, high).eval()
    for param in module.parameters():
        param.requires_grad_(False)  # an inference-only artefact: outputs convert to numpy directly
    return module


def export_actor(
    model: DDPG,
    path: str | pathlib.Path | io.BufferedIOBase,
    agent: int = 0,
    method: str = "script",
) -> th.jit.ScriptModule | th.export.ExportedProgram:
    """Save agent ``agent``'s actor as a standalone file that runs with torch alone.

    - ``"script"`` (default): ``torch.jit.script``, any leading batch shape; load with ``torch.jit.load(path)``.
    - ``"trace"``: ``torch.jit.trace`` on a (1, agent_obs_dim) example; load with ``torch.jit.load(path)``.
    - ``"export"``: ``torch.export`` (TorchScript's successor) with a dynamic batch dimension, input (B, agent_obs_dim);
      load with ``torch.export.load(path).module()``.

    :param model: A trained HCMIX/QMIX/VDN-DDPG model.
    :param path: Output file (or a writable binary buffer).
    :param agent: Agent index in [0, n_agents).
    :param method: ``"script"``, ``"trace"`` or ``"export"``.
    :return: The compiled module (or exported program) that was saved.
    :raises ValueError: On an unknown ``method`` or an out-of-range ``agent``.
    """
    if method not in EXPORT_METHODS:
        raise ValueError(f"method must be one of {list(EXPORT_METHODS)}, got {method!r}")
    module = agent_actor(model, agent)
    example = th.zeros(2, model.joint_layout.agent_obs_dim)
    if isinstance(path, (str, pathlib.Path)):
        pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
        path = str(path)
    if method == "export":
        batch = th.export.Dim("batch", min=1)
        program = th.export.export(module, (example,), dynamic_shapes=({0: batch},))
        th.export.save(program, path)
        return program
    compiled = th.jit.script(module) if method == "script" else th.jit.trace(module, example)
    th.jit.save(compiled, path)
    return compiled
