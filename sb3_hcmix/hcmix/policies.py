"""Factored actor-critic policy of HCMIX/QMIX/VDN-DDPG.

- :class:`FactoredActor`: one deterministic policy per agent, mu_i(o_i) -> a_i in [-1, 1], read from the joint
  observation ``[o_0, ..., o_{n-1}, s]`` and written back as the joint action ``[a_0, ..., a_{n-1}]``.
- :class:`FactoredCritic`: per-agent critics Q_i(o_i, a_i) for all agents in one batched module, plus the mixer
  (so the critic optimizer, the critic target and SB3's ``critic``/``critic_target`` aliases all cover the mixer).
- :class:`HCMIXPolicy`: holds both and their targets, with the attribute names TD3/DDPG expect.

The three classes SB3's policy protocol needs, each with its argument checks; the per-agent MLPs they are made of are
:mod:`sb3_hcmix.hcmix.networks`, the mixers :mod:`sb3_hcmix.mixers`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_hcmix.hcmix.networks import AgentMLP
from sb3_hcmix.layout import JointLayout, as_joint_layout
from sb3_hcmix.mixers import (
    MIXERS,
    Mixer,
    build_mixer,
    check_mixer_class,
    check_mixer_name,
)


class FactoredActor(BasePolicy):
    """Decentralised deterministic actors: a_i = tanh(mu_i(o_i)), each from its own observation only.

    :param observation_space: Joint observation space, shape (layout.obs_dim,).
    :param action_space: Joint action space, shape (layout.action_dim,).
    :param joint_layout: Block sizes of the joint vectors.
    :param net_arch: Hidden layer widths of each agent's network.
    :param activation_fn: Activation function.
    :param share_params: One network for all agents (with an agent-id one-hot appended to o_i, as EPyMARL's
        ``obs_agent_id``) instead of separate weights per agent.
    :param normalize_images: Unused (SB3 signature compatibility).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        joint_layout: JointLayout,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        share_params: bool = True,
        normalize_images: bool = True,
    ) -> None:
        super().__init__(observation_space, action_space, normalize_images=normalize_images, squash_output=True)
        self.joint_layout = joint_layout
        self.net_arch = list(net_arch)
        self.activation_fn = activation_fn
        self.share_params = share_params
        self.mu = AgentMLP(
            joint_layout.n_agents,
            joint_layout.agent_obs_dim,
            joint_layout.agent_action_dim,
            self.net_arch,
            activation_fn,
            shared=share_params,
            agent_id=share_params,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                joint_layout=self.joint_layout,
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                share_params=self.share_params,
            )
        )
        return data

    def forward_preactivation(self, obs: th.Tensor) -> th.Tensor:
        """(B, obs_dim) joint observations -> (B, n, action_dim) pre-tanh actions."""
        agent_obs, _ = self.joint_layout.split_obs(obs.float())
        return self.mu(agent_obs)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """(B, obs_dim) joint observations -> (B, action_dim) joint actions in [-1, 1]."""
        return th.tanh(self.forward_preactivation(obs)).flatten(1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # deterministic policy: exploration noise is added by the algorithm, not here
        return self(observation)  # type: ignore[arg-type]


class FactoredCritic(BaseModel):
    """Per-agent critics Q_i(o_i, a_i), batched over agents, and the mixer that turns them into Q_tot(s, a).

    With ``n_critics=2`` (TD3's twin critics) it holds two independent value factorisations, each its own per-agent
    critics and its own mixer; the TD target takes the smaller of their Q_tot, the actor follows the first. The first
    factorisation is ``q_net`` / ``mixer``, the others ``twin_q_nets`` / ``twin_mixers``.

    :param observation_space: Joint observation space.
    :param action_space: Joint action space.
    :param joint_layout: Block sizes of the joint vectors.
    :param net_arch: Hidden layer widths of each agent's critic.
    :param mixer: A built-in mixer's name (``"hgcn"``, ``"qmix"``, ``"vdn"``) or a :class:`sb3_hcmix.mixers.Mixer`
        subclass.
    :param activation_fn: Activation function.
    :param share_params: One critic network for all agents (FACMAC) instead of separate weights.
    :param agent_id: Append the agent-id one-hot to the shared critic's input (FACMAC gives it none).
    :param mixer_kwargs: Keyword arguments of the mixer class (besides the three sizes, see
        :func:`sb3_hcmix.mixers.build_mixer`).
    :param n_critics: Number of independent value factorisations (1, or 2 for TD3's twin critics).
    :param layer_norm: Layer normalisation in the hidden layers of the per-agent critics (:class:`AgentMLP`).
    :param normalize_images: Unused (SB3 signature compatibility).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        joint_layout: JointLayout,
        net_arch: list[int],
        mixer: str | type[Mixer] = "hgcn",
        activation_fn: type[nn.Module] = nn.ReLU,
        share_params: bool = True,
        agent_id: bool = False,
        mixer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 1,
        layer_norm: bool = False,
        normalize_images: bool = True,
    ) -> None:
        super().__init__(observation_space, action_space, normalize_images=normalize_images)
        self.joint_layout = joint_layout
        self.share_params = share_params
        self.agent_id = agent_id and share_params
        # SB3's ContinuousCritic attribute, read by some callers; nothing is shared with the actor here
        self.share_features_extractor = False
        self.n_critics = n_critics
        n = joint_layout.n_agents
        in_dim = joint_layout.agent_obs_dim + joint_layout.agent_action_dim
        mixer_class = MIXERS[check_mixer_name(mixer)] if isinstance(mixer, str) else mixer

        def q_net() -> AgentMLP:
            return AgentMLP(n, in_dim, 1, list(net_arch), activation_fn, shared=share_params, agent_id=self.agent_id,
                            layer_norm=layer_norm)

        def build() -> Mixer:
            return build_mixer(mixer_class, n, joint_layout.state_dim, joint_layout.agent_obs_dim, mixer_kwargs)

        self.q_net = q_net()
        self.mixer = build()
        # empty for one critic: no state_dict keys, no random draws, the single-critic model is unchanged
        self.twin_q_nets = nn.ModuleList()
        self.twin_mixers = nn.ModuleList()
        for _ in range(n_critics - 1):
            self.twin_q_nets.append(q_net())
            self.twin_mixers.append(build())

    def split(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(B, obs_dim) -> agent observations (B, n, agent_obs_dim) and state (B, state_dim)."""
        return self.joint_layout.split_obs(obs.float())

    def agent_q_values(self, agent_obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """(B, n, obs_dim) observations and (B, action_dim) joint actions -> (B, n) per-agent values Q_i(o_i, a_i)."""
        return self.q_net(th.cat([agent_obs, self.joint_layout.split_actions(actions)], dim=-1)).squeeze(-1)

    def q_tot(self, obs: th.Tensor, actions: th.Tensor, frozen_mixer: bool = False) -> th.Tensor:
        """(B, obs_dim), (B, action_dim) -> (B, 1) mixed team value Q_tot(s, a).

        :param obs: Joint observations.
        :param actions: Joint actions.
        :param frozen_mixer: Treat the mixer's parameters as constants (the same value; gradients reach the agent
            values and, through them, the actions, but not the mixer). Used for the actor loss, where it is cheaper.
        """
        agent_obs, state = self.split(obs)
        agent_qs = self.agent_q_values(agent_obs, actions)
        if frozen_mixer:
            return self.mixer.frozen_forward(agent_qs, state, agent_obs)
        return self.mixer(agent_qs, state, agent_obs)

    def q_tots(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """(B, obs_dim), (B, action_dim) -> every factorisation's Q_tot (B, 1), the first one first."""
        agent_obs, state = self.split(obs)
        inputs = th.cat([agent_obs, self.joint_layout.split_actions(actions)], dim=-1)
        nets = [(self.q_net, self.mixer), *zip(self.twin_q_nets, self.twin_mixers)]
        return tuple(mixer(q_net(inputs).squeeze(-1), state, agent_obs) for q_net, mixer in nets)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """SB3's ContinuousCritic interface: a tuple of ``n_critics`` Q_tot values (B, 1)."""
        return self.q_tots(obs, actions)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """SB3's ContinuousCritic interface: Q_tot (B, 1)."""
        return self.q_tot(obs, actions)


class HCMIXPolicy(BasePolicy):
    """Policy (factored actor + factored critic with mixer, and their targets) for HCMIX/QMIX/VDN-DDPG.

    :param observation_space: Joint observation space ``Box((layout.obs_dim,))``.
    :param action_space: Joint action space ``Box((layout.action_dim,))``.
    :param lr_schedule: Learning rate schedule (could be constant).
    :param joint_layout: The env's :class:`sb3_hcmix.JointLayout`, or a mapping of its four sizes (stored as
        ``layout.to_dict()``); the algorithm fills it in from the env, so ``load`` without an env can rebuild the
        policy.
    :param net_arch: Hidden widths of each agent's networks: a list for both, or ``dict(pi=[...], qf=[...])``.
        Default ``[64, 64]`` (the paper's Table 2).
    :param activation_fn: Activation function.
    :param mixer: A built-in mixer by name: ``"hgcn"`` (HCMIX, the default), ``"qmix"`` or ``"vdn"``
        (:data:`sb3_hcmix.mixers.MIXERS`); ``None`` with ``mixer_class``.
    :param mixer_class: Any :class:`sb3_hcmix.mixers.Mixer` subclass instead of a built-in name (SB3's
        ``*_class`` / ``*_kwargs`` style); built as ``mixer_class(n_agents=..., state_dim=..., agent_obs_dim=...,
        **mixer_kwargs)``.
    :param mixer_kwargs: Keyword arguments of the mixer class, the one place for its sizes, built-in or not: e.g.
        ``{"embed_dim": 16, "hypernet_embed": 32}`` (QMIX), ``{"n_edges": 16, "self_loops": True, "incidence":
        "relu"}`` (HGCN; :class:`sb3_hcmix.mixers.HGCNMixer`). ``None``: the class's defaults.
    :param share_actor_params: One actor network for all agents (agent-id one-hot appended) instead of separate weights.
    :param share_critic_params: One per-agent critic network for all agents (FACMAC) instead of separate weights.
    :param critic_agent_id: Append the agent-id one-hot to the shared critic's input.
    :param critic_layer_norm: Layer normalisation in the hidden layers of the per-agent critics (off: the paper's
        critics).
    :param normalize_images: Unused (SB3 signature compatibility).
    :param optimizer_class: The optimizer, ``th.optim.Adam`` by default.
    :param optimizer_kwargs: Extra keyword arguments of the optimizer (not the learning rate); default for Adam:
        ``{"fused": True}``.
    :param n_critics: Number of independent value factorisations (per-agent critics and mixer each): 1 (DDPG), or
        2 for TD3's clipped double-Q target (the smaller of the two Q_tot).
    """

    actor: FactoredActor
    actor_target: FactoredActor
    critic: FactoredCritic
    critic_target: FactoredCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        joint_layout: Mapping[str, int] | JointLayout | None = None,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        mixer: str | None = None,
        mixer_class: type[Mixer] | None = None,
        mixer_kwargs: dict[str, Any] | None = None,
        share_actor_params: bool = True,
        share_critic_params: bool = True,
        critic_agent_id: bool = False,
        critic_layer_norm: bool = False,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 1,
    ) -> None:
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            # the fused kernel is far faster than the per-tensor loop for these many small tensors (docs/BENCHMARKS.md, Code choices)
            optimizer_kwargs = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
            squash_output=True,
        )
        layout = _checked_layout(observation_space, action_space, joint_layout)
        mixer = _checked_mixer(mixer, mixer_class, mixer_kwargs)
        if isinstance(n_critics, bool) or not isinstance(n_critics, int) or n_critics not in (1, 2):
            raise ValueError(f"n_critics must be 1 or 2 (twin critics) for HCMIX/QMIX/VDN-DDPG, got {n_critics!r}")
        for name, value in (
            ("share_actor_params", share_actor_params),
            ("share_critic_params", share_critic_params),
            ("critic_agent_id", critic_agent_id),
            ("critic_layer_norm", critic_layer_norm),
        ):
            if not isinstance(value, bool):
                raise TypeError(f"{name} must be a bool, got {value!r}")
        if net_arch is None:
            net_arch = [64, 64]
        actor_arch, critic_arch = _split_net_arch(net_arch)

        self.joint_layout = layout
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.mixer_name = mixer
        self.share_actor_params = share_actor_params
        self.share_critic_params = share_critic_params
        self.critic_agent_id = critic_agent_id
        self.critic_layer_norm = critic_layer_norm
        self.mixer_class = mixer_class
        self.mixer_kwargs = None if mixer_kwargs is None else dict(mixer_kwargs)
        self.n_critics = n_critics
        common = dict(observation_space=observation_space, action_space=action_space, joint_layout=layout,
                      activation_fn=activation_fn, normalize_images=normalize_images)
        self.actor_kwargs = dict(**common, net_arch=actor_arch, share_params=share_actor_params)
        self.critic_kwargs = dict(**common, net_arch=critic_arch, mixer=mixer_class if mixer_class is not None else mixer,
                                  share_params=share_critic_params, agent_id=critic_agent_id,
                                  mixer_kwargs=dict(mixer_kwargs or {}), n_critics=n_critics,
                                  layer_norm=critic_layer_norm)
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.actor = self.make_actor()
        self.actor_target = self.make_actor()
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.actor.optimizer = self.optimizer_class(
            self.actor.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )
        # the mixer lives inside the critic: one optimizer, one target, one Polyak update cover both
        self.critic = self.make_critic()
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )
        # targets are never trained
        self.actor_target.set_training_mode(False)
        self.critic_target.set_training_mode(False)
        for param in [*self.actor_target.parameters(), *self.critic_target.parameters()]:
            param.requires_grad_(False)

    def make_actor(self) -> FactoredActor:
        """A fresh :class:`FactoredActor` on the policy's device."""
        return FactoredActor(**self.actor_kwargs).to(self.device)  # type: ignore[arg-type]

    def make_critic(self) -> FactoredCritic:
        """A fresh :class:`FactoredCritic` (with its mixer) on the policy's device."""
        return FactoredCritic(**self.critic_kwargs).to(self.device)  # type: ignore[arg-type]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                joint_layout=self.joint_layout.to_dict(),
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                mixer=self.mixer_name,
                mixer_class=self.mixer_class,
                mixer_kwargs=self.mixer_kwargs,
                share_actor_params=self.share_actor_params,
                share_critic_params=self.share_critic_params,
                critic_agent_id=self.critic_agent_id,
                critic_layer_norm=self.critic_layer_norm,
                lr_schedule=self._dummy_schedule,  # not needed to load the policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                n_critics=self.n_critics,
            )
        )
        return data

    def forward(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # deterministic actors: ``deterministic`` is ignored, exploration noise is the algorithm's
        return self.actor(observation)  # type: ignore[arg-type]

    def set_training_mode(self, mode: bool) -> None:
        """Put the online actor and critic in training (True) or evaluation (False) mode.

        SB3 flips the mode twice per env step (predict, then train); ``nn.Module.train`` recurses through every
        submodule each time (its cost: docs/BENCHMARKS.md, Code choices), so the flags are set from a cached flat list instead
        (same effect: nothing in these networks overrides ``train()``).

        :param mode: Training mode flag.
        """
        modules = self.__dict__.get("_online_modules")
        if modules is None:
            modules = [*self.actor.modules(), *self.critic.modules()]
            self.__dict__["_online_modules"] = modules  # plain attribute: not a registered submodule list
        for module in modules:
            # bypass nn.Module.__setattr__ (the slow path for plain attributes); ``training`` lives in __dict__
            module.__dict__["training"] = mode
        self.training = mode


def _checked_layout(observation_space: spaces.Space, action_space: spaces.Space,
                    joint_layout: Mapping[str, int] | JointLayout | None) -> JointLayout:
    """The policy's :class:`JointLayout`, checked against the flat Box spaces it must split."""
    if joint_layout is None:
        raise ValueError(
            "HCMIXPolicy needs joint_layout (a sb3_hcmix.JointLayout or a mapping of its four sizes); "
            "HCMIXDDPG fills it in from an env exposing `joint_layout`"
        )
    layout = as_joint_layout(joint_layout)
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"HCMIXPolicy needs a Box action space, got {action_space}")
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise TypeError(f"HCMIXPolicy needs a flat Box observation space, got {observation_space}")
    if observation_space.shape != (layout.obs_dim,):
        raise ValueError(
            f"observation space shape {observation_space.shape} does not match joint_layout {layout} "
            f"(expected ({layout.obs_dim},))"
        )
    if action_space.shape != (layout.action_dim,):
        raise ValueError(
            f"action space shape {action_space.shape} does not match joint_layout {layout} "
            f"(expected ({layout.action_dim},))"
        )
    return layout


def _checked_mixer(mixer: str | None, mixer_class: type[Mixer] | None, mixer_kwargs: Any) -> str | None:
    """The built-in mixer's name (``None`` with a ``mixer_class``), after checking the three mixer arguments."""
    if mixer_class is not None:
        check_mixer_class(mixer_class)
        if mixer is not None and MIXERS.get(mixer) is not mixer_class:
            raise ValueError(f"pass mixer (a name) or mixer_class, not both: got mixer={mixer!r} and "
                             f"mixer_class={mixer_class.__name__}")
        mixer = None
    else:
        mixer = check_mixer_name("hgcn" if mixer is None else mixer)
    if mixer_kwargs is not None and not isinstance(mixer_kwargs, dict):
        raise TypeError(f"mixer_kwargs must be a dict or None, got {type(mixer_kwargs).__name__}: {mixer_kwargs!r}")
    return mixer


def _split_net_arch(net_arch: list[int] | dict[str, list[int]]) -> tuple[list[int], list[int]]:
    """(actor widths, critic widths) of a ``net_arch`` list (both) or ``dict(pi=[...], qf=[...])``."""
    if isinstance(net_arch, dict):
        unknown = set(net_arch) - {"pi", "qf"}
        if unknown or not {"pi", "qf"} <= set(net_arch):
            raise ValueError(f"net_arch as a dict needs exactly the keys 'pi' and 'qf', got {sorted(net_arch)}")
        return list(net_arch["pi"]), list(net_arch["qf"])
    return list(net_arch), list(net_arch)


MlpPolicy = HCMIXPolicy
