"""HCMIX-DDPG (and QMIX-DDPG, VDN-DDPG): value-factorised multi-agent DDPG on SB3's DDPG.

The joint env packs every agent's observation and the global state into one flat observation and takes the joint
action (see :class:`sb3_hcmix.layout.JointLayout`); this algorithm keeps SB3's rollout, replay buffer, logging, callbacks
and save/load machinery and replaces the networks (:mod:`sb3_hcmix.hcmix.policies`) and the loss (:meth:`train`):

- critic: one-step TD on the mixed team value Q_tot(s, a) = f(Q_1(o_1, a_1), ..., Q_n(o_n, a_n); s, o) with the team
  reward, bootstrapping through time-limit truncations;
- actors: FACMAC's centralised policy gradient through the mixer, -Q_tot(s, mu_1(o_1), ..., mu_n(o_n)) plus a small
  penalty on the pre-tanh actions;
- Polyak targets for actors, critics and mixer; Gaussian exploration noise after a uniform warm-up, plus the paper's
  per-agent epsilon-random actions as an option.

One job, the algorithm, in ~570 lines: the constructor's SB3 signature and docstring and the SB3 methods it overrides
(setup, rollout action choice, the train step, save/load checks) belong together, as in SB3's own ``td3.py``; the
constructor (~80 lines, SB3's 30 arguments passed on and checked) is the one function over 80 lines; the
networks are :mod:`sb3_hcmix.hcmix.policies`, the mixers :mod:`sb3_hcmix.mixers`, the actor export
:mod:`sb3_hcmix.hcmix.export`.
"""

from __future__ import annotations

import io
import pathlib
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_hcmix.demonstrations import DemonstrationPolicy, check_n_steps, copy_transitions, fill_replay_buffer
from sb3_hcmix.hcmix import export
from sb3_hcmix.hcmix.policies import HCMIXPolicy, MlpPolicy
from sb3_hcmix.layout import JointLayout, as_joint_layout
from sb3_hcmix.mixers import Mixer, check_mixer_class, check_mixer_name
from sb3_hcmix.presets import learning_rate_schedule

SelfHCMIXDDPG = TypeVar("SelfHCMIXDDPG", bound="HCMIXDDPG")


class HCMIXDDPG(DDPG):
    """Hypergraph-convolution-mix DDPG (He et al. 2023), a FACMAC-style value-factorised multi-agent DDPG.

    The number of agents and the observation layout come from the env's ``joint_layout`` attribute (a
    :class:`sb3_hcmix.JointLayout` or a mapping of its four sizes), or from ``policy_kwargs["joint_layout"]`` for an
    env without one; nothing else needs to be passed. A PettingZoo ``ParallelEnv`` becomes such an env with
    :class:`sb3_hcmix.wrappers.ParallelJointEnv`.

    :param policy: The policy model to use (``"MlpPolicy"`` or an :class:`HCMIXPolicy` subclass).
    :param env: The joint multi-agent environment (a ``gymnasium.Env`` or ``VecEnv``, with its ``joint_layout``),
        or ``None`` when loading a trained model.
    :param learning_rate: Adam learning rate of actors and critic/mixer (a float, a schedule of the progress, or
        ``"lin_<rate>"`` for a rate decaying linearly to 0 over ``learn()``, as in a preset).
    :param buffer_size: Size of the replay buffer.
    :param learning_starts: Number of uniform random warm-up steps before learning starts.
    :param batch_size: Minibatch size of each gradient update.
    :param tau: Polyak coefficient of the targets (actors, critics, mixer); FACMAC's 0.001.
    :param gamma: Discount factor.
    :param train_freq: Update the model every ``train_freq`` steps (or ``(n, "episode")``).
    :param gradient_steps: Gradient steps after each rollout (``-1``: as many as env steps collected).
    :param action_noise: Exploration noise on the joint action; ``None`` builds a Gaussian noise of scale
        ``action_noise_sigma``.
    :param action_noise_sigma: Standard deviation of the default Gaussian action noise (in [-1, 1] action units);
        0 disables it. Ignored when ``action_noise`` is given.
    :param epsilon: The paper's epsilon-greedy: after the warm-up, each agent's action is replaced, with probability
        ``epsilon`` and independently per agent and env, by a uniform random action in [-1, 1].
    :param epsilon_hold: How long an epsilon choice lasts: ``"step"`` (the paper's; drawn anew every step) or
        ``"episode"`` (drawn when an env's episode starts, the same agents acting with the same random action until it
        ends: committed exploration, for envs where an action pays only when held, such as a target to fly to).
    :param mixer: A built-in mixer by name, ``"hgcn"`` (HCMIX), ``"qmix"`` or ``"vdn"``; stored in
        ``policy_kwargs["mixer"]``.
    :param mixer_class: Your own :class:`sb3_hcmix.mixers.Mixer` subclass instead of a built-in name (then
        ``mixer`` must be ``None``); stored in ``policy_kwargs["mixer_class"]`` (the class must be importable to
        ``load`` the model).
    :param mixer_kwargs: Keyword arguments of the mixer class, built-in or your own: its sizes, e.g.
        ``{"n_edges": 16, "incidence": "relu"}`` for HGCN (:class:`sb3_hcmix.mixers.HGCNMixer`); stored in
        ``policy_kwargs["mixer_kwargs"]``.
    :param actor_reg_coef: Weight of FACMAC's mean squared pre-tanh action penalty in the actor loss.
    :param policy_delay: Update the actors and the targets once every ``policy_delay`` critic updates (TD3's delayed
        policy update; 1: every update, as DDPG).
    :param actor_learning_starts: Gradient steps of the critic (and the Polyak updates of the targets) before the
        actors' first update: a critic warm-up, so that the actors are first moved by a critic fitted to the data of
        the policy they start from, not by an untrained one (0, the default: from the first gradient step).
    :param target_policy_noise: Standard deviation of the Gaussian noise added to the target actions in the TD
        target (TD3's target policy smoothing, in [-1, 1] action units); 0 disables it (DDPG).
    :param target_noise_clip: Limit of the absolute value of the target policy smoothing noise.
    :param max_grad_norm: Clip the gradient norm of the critic (with the mixer) and of the actors to this value before
        each step (FACMAC's 0.5); ``None`` disables clipping. With ``tau=0.001`` it is what keeps the QMIX/HGCN
        mixing weights bounded and the critic from diverging (docs/ALGORITHMS.md).
    :param reward_centering: Step size of a running mean of the rewards that is subtracted from them in the TD target
        (Naik et al. 2024, "Reward centering"); ``0`` disables it. Subtracting a constant is policy-invariant here
        (time limits bootstrap) and removes the common part r_mean / (1 - gamma) of every value. Measured, it does
        not stop the QMIX/HGCN collapse that clipping and ``tau=0.001`` stop, so it is off by default
        (docs/ALGORITHMS.md).
    :param clip_td_target: Clamp the bootstrapped value Q_tot^target(s') of the TD target to
        [r_min / (1 - gamma), r_max / (1 - gamma)], where r_min and r_max are the smallest and largest rewards
        sampled in training so far: the discounted value of any policy lies in that range, so the clamp only
        removes values no policy can reach (an over-estimated far field, docs/ALGORITHMS.md). Needs ``n_steps=1``.
    :param bc_coef: Weight of a behaviour-cloning term on the actors, the mean squared difference between the
        actors' and the demonstrated actions on a minibatch of the demonstrations of :meth:`add_demonstrations`
        (DDPGfD, Nair et al. 2018): a float >= 0 or ``"lin_<value>"`` for a weight decaying linearly to 0 over
        ``learn()``; 0 (the default) switches it off, and without demonstrations it has no effect.
    :param bc_q_filter: Clone a demonstrated action only where the critic values it above the actors' own action
        (Nair et al.'s Q-filter), so the actors can improve on the demonstrator.
    :param bc_normalize_q: Divide the actors' Q_tot term by the minibatch's mean |Q_tot| (no gradient through the
        divisor; TD3+BC, Fujimoto & Gu 2021), so that ``bc_coef`` weighs the cloning against a Q term of unit
        scale whatever the rewards' scale: ``bc_coef=0.4`` is TD3+BC's alpha = 2.5. Off by default.
    :param counterfactual_actions: After every env step, also store this many transitions from the same states
        with perturbed actions, evaluated by the env itself (0, the default: off). The env must answer
        ``simulate_actions(actions)`` for (n_envs, k, action_dim) actions with the next observations, rewards and
        terminations of each from its present state, leaving the state as it is (the AeBS env's ``AeBSVecEnv``
        does). A simulator's free counterfactuals give the critic what one trajectory cannot: the same state under
        different actions, hence the reward's action slope (Dyna with the true model, docs/ALGORITHMS.md). Needs
        ``n_steps=1``, no ``optimize_memory_usage`` and no ``VecNormalize``.
    :param counterfactual_noise: Standard deviation of the Gaussian perturbation of the counterfactual actions
        around the action taken, in [-1, 1] action units (clipped to the bounds).
    :param replay_buffer_class: Replay buffer class (default :class:`ReplayBuffer`).
    :param replay_buffer_kwargs: Keyword arguments of the replay buffer on creation.
    :param optimize_memory_usage: SB3's memory-efficient replay buffer (incompatible with timeout handling).
    :param n_steps: n-step returns (SB3's ``NStepReplayBuffer``) when > 1.
    :param stats_window_size: Episodes averaged by the rollout logs.
    :param tensorboard_log: The log location for tensorboard (if None, no logging).
    :param policy_kwargs: Keyword arguments of the policy (see :class:`HCMIXPolicy`: ``net_arch``, ``n_critics``
        (2: TD3's twin critics, the TD target takes the smaller Q_tot), ``share_actor_params``,
        ``share_critic_params``, ``critic_agent_id``, ``critic_layer_norm``; the mixer's sizes go in
        ``mixer_kwargs``).
    :param verbose: Verbosity level: 0 none, 1 info, 2 debug.
    :param seed: Seed for the pseudo random generators.
    :param device: Device (``"cpu"``, ``"cuda"``, ``"auto"``).
    :param _init_setup_model: Whether to build the networks at creation.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: HCMIXPolicy
    #: Mixer used when neither ``mixer`` nor ``policy_kwargs["mixer"]`` is given.
    default_mixer: ClassVar[str] = "hgcn"

    def __init__(
        self,
        policy: str | type[HCMIXPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 1_000,
        batch_size: int = 256,
        tau: float = 0.001,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        action_noise_sigma: float = 0.1,
        epsilon: float = 0.0,
        epsilon_hold: str = "step",
        mixer: str | None = None,
        mixer_class: type[Mixer] | None = None,
        mixer_kwargs: dict[str, Any] | None = None,
        actor_reg_coef: float = 1e-3,
        policy_delay: int = 1,
        actor_learning_starts: int = 0,
        target_policy_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        max_grad_norm: float | None = 0.5,
        reward_centering: float = 0.0,
        clip_td_target: bool = False,
        bc_coef: float | str = 0.0,
        bc_q_filter: bool = True,
        bc_normalize_q: bool = False,
        counterfactual_actions: int = 0,
        counterfactual_noise: float = 0.1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        # SB3 would only assert; say what is wrong before it does
        _check_action_space(env)
        _check_exploration_and_stabilizers(epsilon, action_noise_sigma, max_grad_norm, reward_centering)
        if epsilon_hold not in EPSILON_HOLDS:
            raise ValueError(f"epsilon_hold must be one of {EPSILON_HOLDS}, got {epsilon_hold!r}")
        _check_td3_options(policy_delay, target_policy_noise, target_noise_clip)
        if (isinstance(actor_learning_starts, bool) or not isinstance(actor_learning_starts, (int, np.integer))
                or actor_learning_starts < 0):
            raise ValueError(f"actor_learning_starts must be an integer >= 0 (gradient steps), got {actor_learning_starts!r}")
        if not isinstance(clip_td_target, bool):
            raise TypeError(f"clip_td_target must be a bool, got {clip_td_target!r}")
        if clip_td_target and n_steps != 1:
            # an n-step reward is a discounted sum, so its extremes do not bound the one-step rewards' value
            raise ValueError(f"clip_td_target=True needs n_steps=1, got n_steps={n_steps!r}")
        if clip_td_target and not (isinstance(gamma, (int, float)) and gamma < 1):
            raise ValueError(f"clip_td_target=True needs gamma < 1 (the bounds are r / (1 - gamma)), got gamma={gamma!r}")
        _check_behaviour_cloning(bc_coef, bc_q_filter)
        if not isinstance(bc_normalize_q, bool):
            raise TypeError(f"bc_normalize_q must be a bool, got {bc_normalize_q!r}")
        _check_counterfactuals(counterfactual_actions, counterfactual_noise, n_steps, optimize_memory_usage)
        policy_kwargs = _mixer_in_policy_kwargs(policy_kwargs, mixer, mixer_class, mixer_kwargs, self.default_mixer)
        super().__init__(
            policy=policy,
            env=env,  # type: ignore[arg-type]
            learning_rate=learning_rate_schedule(learning_rate),
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self._stats_window_size = stats_window_size
        # DDPG's constructor fixed TD3's three options; these are HCMIX-DDPG's own
        self.policy_delay = int(policy_delay)
        self.actor_learning_starts = int(actor_learning_starts)
        self.target_policy_noise = float(target_policy_noise)
        self.target_noise_clip = float(target_noise_clip)
        self.epsilon = float(epsilon)
        self.epsilon_hold = epsilon_hold
        #: epsilon_hold="episode": (which agents act randomly (n_envs, M), their actions (n_envs, M, d)) this episode
        self._held_epsilon: tuple[np.ndarray, np.ndarray] | None = None
        self.actor_reg_coef = float(actor_reg_coef)
        self.max_grad_norm = None if max_grad_norm is None else float(max_grad_norm)
        self.reward_centering = float(reward_centering)
        #: running mean of the rewards subtracted in the TD target (None until the first gradient step)
        self.reward_offset: float | None = None
        self.clip_td_target = clip_td_target
        #: (smallest, largest) reward sampled in training so far, the bounds of ``clip_td_target`` (None before)
        self.reward_range: tuple[float, float] | None = None
        self.bc_coef = bc_coef
        self.bc_q_filter = bc_q_filter
        self.bc_normalize_q = bc_normalize_q
        #: the demonstrations of :meth:`add_demonstrations` (not saved with the model, as the replay buffer)
        self.demo_buffer: ReplayBuffer | None = None
        self.action_noise_sigma = float(action_noise_sigma)
        self.counterfactual_actions = int(counterfactual_actions)
        self.counterfactual_noise = float(counterfactual_noise)
        #: (actions, next observations, rewards, terminations) the env simulated for the step being taken
        self._pending_counterfactuals: tuple[np.ndarray, ...] | None = None
        self._counterfactual_rng: np.random.Generator | None = None
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, HCMIXPolicy)):
            raise TypeError(f"{type(self).__name__} needs an HCMIXPolicy (or 'MlpPolicy'), got {self.policy_class!r}")
        self._epsilon_rng: np.random.Generator | None = None

        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @property
    def joint_layout(self) -> JointLayout:
        """The :class:`sb3_hcmix.JointLayout` the policy was built for."""
        return self.policy.joint_layout

    def _env_layout(self) -> JointLayout | None:
        """The layout announced by the env (None without an env or when the env has none)."""
        if self.env is None:
            return None
        try:
            layout = self.env.get_attr("joint_layout")[0]
        except AttributeError:
            layout = None
        if layout is None:
            return None
        return as_joint_layout(layout, "env.joint_layout")

    def _setup_model(self) -> None:
        layout = self._env_layout()
        stored = self.policy_kwargs.get("joint_layout")
        stored = None if stored is None else as_joint_layout(stored, "policy_kwargs['joint_layout']")
        if layout is not None:
            if stored is not None and stored != layout:
                raise ValueError(f"the env's joint_layout {layout} differs from policy_kwargs['joint_layout'] {stored}")
            self.policy_kwargs["joint_layout"] = layout.to_dict()
        elif stored is not None:
            self.policy_kwargs["joint_layout"] = stored.to_dict()
        else:
            where = f"got {_env_name(self.env)} without it" if self.env is not None else "built without an env"
            raise TypeError(
                f"{type(self).__name__} needs a joint multi-agent env exposing `joint_layout` (a sb3_hcmix.JointLayout "
                "or a mapping of n_agents, agent_obs_dim, agent_action_dim, state_dim), e.g. "
                "sb3_hcmix.wrappers.ParallelJointEnv(a PettingZoo ParallelEnv) or env.MultiAeBSJointEnv, or "
                f"policy_kwargs['joint_layout']; {where}"
            )
        if self.replay_buffer_class is None and not self.optimize_memory_usage:
            # bootstrap at time-limit truncations (the 50-step episode limit is not a terminal state)
            self.replay_buffer_kwargs.setdefault("handle_timeout_termination", True)
        if self.action_noise is None and self.action_noise_sigma > 0 and self.env is not None:
            dim = int(np.prod(self.action_space.shape))
            self.action_noise = NormalActionNoise(np.zeros(dim), self.action_noise_sigma * np.ones(dim))
        if getattr(self, "_epsilon_rng", None) is None:
            self._epsilon_rng = np.random.default_rng(self.seed)
        if getattr(self, "_counterfactual_rng", None) is None:
            self._counterfactual_rng = _counterfactual_generator(self.seed)
        self._bc_schedule = learning_rate_schedule(self.bc_coef, "bc_coef")
        super()._setup_model()
        # cached once: building these lists walks every submodule, which costs more than the small updates themselves
        self._actor_params = list(self.actor.parameters())
        self._actor_target_params = list(self.actor_target.parameters())
        self._critic_params = list(self.critic.parameters())
        self._critic_target_params = list(self.critic_target.parameters())
        # one Polyak update over critics, mixer and actors (same tau): two foreach kernels instead of two ops a tensor
        self._polyak_params = [*self._critic_params, *self._actor_params]
        self._polyak_target_params = [*self._critic_target_params, *self._actor_target_params]

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed python, numpy, torch, the env, the action space and the epsilon-exploration generator.

        :param seed: The seed (None: leave everything as it is).
        """
        super().set_random_seed(seed)
        if seed is not None:
            self._epsilon_rng = np.random.default_rng(seed)
            self._counterfactual_rng = _counterfactual_generator(seed)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.mixer = self.critic.mixer
        self.mixer_target = self.critic_target.mixer

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "mixer",
            "mixer_target",
            "_actor_params",
            "_actor_target_params",
            "_critic_params",
            "_critic_target_params",
            "_polyak_params",
            "_polyak_target_params",
            "demo_buffer",
            "_bc_schedule",
            "_pending_counterfactuals",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # the mixer is part of the critic: "policy" holds its weights, "critic.optimizer" its Adam state
        return ["policy", "actor.optimizer", "critic.optimizer"], []

    @classmethod
    def load(cls, path: Any, env: GymEnv | None = None, device: th.device | str = "auto",
             custom_objects: dict[str, Any] | None = None, **kwargs: Any):
        """SB3's ``load``, after checking the file: one-line errors for a missing or damaged file, and a file of
        another mixer refused (``VDNDDPG.load`` of an HCMIX file would otherwise keep the HGCN mixer).

        The file is unpickled: load only model files from a trusted source.
        """
        from sb3_hcmix.utils import read_model_file

        data, saved = read_model_file(path, custom_objects)
        name = getattr(path, "name", path)
        if not (isinstance(data["policy_class"], type) and issubclass(data["policy_class"], HCMIXPolicy)):
            raise TypeError(f"{name!s} holds a {getattr(data['policy_class'], '__name__', '?')} model, not an "
                            f"HCMIX/QMIX/VDN-DDPG one; load it with its own class")
        missing = {"policy", "actor.optimizer", "critic.optimizer"} - saved
        if missing:
            raise ValueError(f"model file {name!s} is damaged: it lacks {', '.join(sorted(missing))}")
        mixer = (data.get("policy_kwargs") or {}).get("mixer")
        custom = (data.get("policy_kwargs") or {}).get("mixer_class") is not None  # any class loads it
        if cls is not HCMIXDDPG and not custom and mixer != cls.default_mixer:  # HCMIXDDPG loads any mixer
            right = {c.default_mixer: c.__name__ for c in (HCMIXDDPG, QMIXDDPG, VDNDDPG)}.get(mixer, "HCMIXDDPG")
            raise TypeError(f"{name!s} holds a model with the {mixer!r} mixer: load it with {right}.load"
                            f"{'' if right == 'HCMIXDDPG' else ' (or HCMIXDDPG.load)'}, not {cls.__name__}.load")
        if hasattr(path, "seek"):
            path.seek(0)
        # not wrapped: what fails from here on is the file against env/device (SB3's own messages say which)
        return super().load(path, env=env, device=device, custom_objects=custom_objects, **kwargs)

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """SB3's ``load_replay_buffer`` with one-line errors for a missing or damaged file (SB3 passes on raw
        pickle errors); the file is unpickled: load only buffers from a trusted source."""
        from sb3_hcmix.utils import file_errors_in_one_line

        previous = self.replay_buffer
        try:
            with file_errors_in_one_line(path, "replay buffer file", ".pkl"):
                super().load_replay_buffer(path, truncate_last_traj)  # asserts that it got a ReplayBuffer
        except ValueError:
            self.replay_buffer = previous  # a file of something else must not replace the buffer in use
            raise

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """Critic/mixer TD step, then the actor step through the mixer, then Polyak updates.

        :param gradient_steps: Number of gradient steps.
        :param batch_size: Minibatch size.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])

        actor_losses, critic_losses, bc_losses = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            rewards = replay_data.rewards
            if self.clip_td_target:
                low, high = th.stack(th.aminmax(rewards)).tolist()  # one reduction, one device sync
                if self.reward_range is not None:
                    low, high = min(low, self.reward_range[0]), max(high, self.reward_range[1])
                self.reward_range = (low, high)
            if self.reward_centering > 0:
                batch_mean = float(rewards.mean())
                if self.reward_offset is None:
                    self.reward_offset = batch_mean
                else:
                    self.reward_offset += self.reward_centering * (batch_mean - self.reward_offset)
                rewards = rewards - self.reward_offset

            target_q = self.td_target(replay_data.next_observations, rewards, replay_data.dones, discounts)
            if self.critic.n_critics > 1:
                current_qs = self.critic.q_tots(replay_data.observations, replay_data.actions)
                critic_loss = sum(F.mse_loss(q, target_q) for q in current_qs)
            else:
                critic_loss = F.mse_loss(self.critic.q_tot(replay_data.observations, replay_data.actions), target_q)
            critic_losses.append(critic_loss.detach())  # no .item() per step: one device sync per train() call
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            if self.max_grad_norm is not None:
                th.nn.utils.clip_grad_norm_(self._critic_params, self.max_grad_norm, foreach=True)
            self.critic.optimizer.step()
            if self._n_updates % self.policy_delay != 0:  # TD3's delayed actor and target updates
                continue
            if self._n_updates <= self.actor_learning_starts:  # the critic's warm-up: its targets follow it
                self._update_targets()
                continue

            # FACMAC: every agent's action from the current actors, the gradient reaches each actor through the mixer
            pre_tanh = self.actor.forward_preactivation(replay_data.observations)
            policy_actions = th.tanh(pre_tanh).flatten(1)
            # the mixer is a constant here (its weights get no actor gradient): the frozen path skips its graph
            actor_loss = self.actor_q_loss(self.critic.q_tot(replay_data.observations, policy_actions,
                                                             frozen_mixer=True))
            if self.actor_reg_coef > 0:
                actor_loss = actor_loss + self.actor_reg_coef * pre_tanh.pow(2).mean()
            bc_weight = self.bc_weight()
            if bc_weight > 0 and self.demo_buffer is not None:
                bc_loss = self.behaviour_cloning_loss(batch_size)
                bc_losses.append(bc_loss.detach())
                actor_loss = actor_loss + bc_weight * bc_loss
            actor_losses.append(actor_loss.detach())
            self.actor.optimizer.zero_grad()
            # only the actor's gradients: skips the critic weight gradients this loss would otherwise accumulate
            actor_loss.backward(inputs=self._actor_params)
            if self.max_grad_norm is not None:
                th.nn.utils.clip_grad_norm_(self._actor_params, self.max_grad_norm, foreach=True)
            self.actor.optimizer.step()
            self._update_targets()

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if len(actor_losses) > 0:
            self.logger.record("train/actor_loss", th.stack(actor_losses).mean().item())
        if len(critic_losses) > 0:
            self.logger.record("train/critic_loss", th.stack(critic_losses).mean().item())
        if self.reward_offset is not None:
            self.logger.record("train/reward_offset", self.reward_offset)
        if len(bc_losses) > 0:
            self.logger.record("train/bc_loss", th.stack(bc_losses).mean().item())
            self.logger.record("train/bc_coef", self.bc_weight())

    def _update_targets(self) -> None:
        """Polyak step of every target network (rate ``tau``); batch-norm statistics are copied."""
        _polyak_update_foreach(self._polyak_params, self._polyak_target_params, self.tau)
        if self.critic_batch_norm_stats or self.actor_batch_norm_stats:
            polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
            polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

    # ------------------------------------------------------------------ demonstrations
    def add_demonstrations(self, policy: DemonstrationPolicy, n_steps: int) -> int:
        """Run ``policy`` for ``n_steps`` env steps in the model's env and store them for training.

        The transitions go into the replay buffer (the critic learns from them as from its own; see
        :func:`sb3_hcmix.demonstrations.fill_replay_buffer`) and into :attr:`demo_buffer`, which nothing overwrites,
        for the behaviour-cloning term (``bc_coef``). A second call adds to the first. The demonstration steps do
        not count as training steps; neither buffer is saved with the model.

        :param policy: ``policy(obs) -> actions`` on the (n_envs, ...) joint observations of the model's env.
        :param n_steps: Number of env steps (rounded up to whole vector steps).
        :return: The number of transitions stored.
        """
        n_steps = check_n_steps(n_steps)

        def buffer(n_transitions: int) -> ReplayBuffer:
            return ReplayBuffer(n_transitions, self.observation_space, self.action_space, device=self.device,
                                n_envs=self.n_envs, handle_timeout_termination=True)

        new = buffer(-(-n_steps // self.n_envs) * self.n_envs)
        added = fill_replay_buffer(self, policy, n_steps, replay_buffer=new)
        copy_transitions(new, self.replay_buffer)  # type: ignore[arg-type]
        if self.demo_buffer is not None:
            combined = buffer(self.demo_buffer.size() * self.n_envs + added)
            copy_transitions(self.demo_buffer, combined)
            copy_transitions(new, combined)
            new = combined
        self.demo_buffer = new
        return added

    def bc_weight(self) -> float:
        """The behaviour-cloning weight now (``bc_coef``, or its linear schedule at the current progress)."""
        schedule = self._bc_schedule
        return float(schedule(self._current_progress_remaining) if callable(schedule) else schedule)

    def actor_q_loss(self, q_tot: th.Tensor) -> th.Tensor:
        """The actors' Q term, -mean Q_tot, divided by the minibatch's mean |Q_tot| with ``bc_normalize_q``."""
        if self.bc_normalize_q:
            return -(q_tot / q_tot.detach().abs().mean().clamp_min(1e-8)).mean()
        return -q_tot.mean()

    def behaviour_cloning_loss(self, batch_size: int) -> th.Tensor:
        """Mean squared difference between the actors' and the demonstrated actions on a demonstration minibatch,
        with the Q-filter where ``bc_q_filter`` (only where Q_tot(s, a_demo) > Q_tot(s, mu(o)))."""
        if self.demo_buffer is None:
            raise ValueError("no demonstrations: call add_demonstrations(policy, n_steps) first")
        demo = self.demo_buffer.sample(batch_size, env=self._vec_normalize_env)
        actions = self.actor(demo.observations)
        error = (actions - demo.actions).pow(2)  # (B, action_dim)
        if self.bc_q_filter:
            with th.no_grad():
                better = self.critic.q_tot(demo.observations, demo.actions) > self.critic.q_tot(demo.observations,
                                                                                               actions)
            error = error * better.to(error.dtype)
        return error.mean()

    @th.no_grad()
    def td_target(self, next_observations: th.Tensor, rewards: th.Tensor, dones: th.Tensor,
                  discounts: th.Tensor | float) -> th.Tensor:
        """The one-step TD target r + discount (1 - done) Q_tot^target(s', mu^target(o') [+ clipped noise]).

        ``dones`` is 0 at time-limit truncations (timeout handling), so those bootstrap. With ``n_critics=2`` the
        target is the smaller of the two target factorisations' Q_tot (TD3's clipped double Q); with
        ``target_policy_noise > 0`` the target actions are smoothed by clipped Gaussian noise (TD3); with
        ``clip_td_target`` the bootstrapped value is clamped to the value range of the rewards sampled so far (shifted
        by the reward centering offset, as the rewards passed here are).

        :return: (B, 1) targets.
        """
        next_actions = self.actor_target(next_observations)
        if self.target_policy_noise > 0:
            noise = next_actions.new_empty(next_actions.shape).normal_(0.0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (next_actions + noise).clamp(-1.0, 1.0)
        if self.critic_target.n_critics > 1:
            next_qs = self.critic_target.q_tots(next_observations, next_actions)
            next_q = th.min(th.cat(next_qs, dim=1), dim=1, keepdim=True).values
        else:
            next_q = self.critic_target.q_tot(next_observations, next_actions)
        if self.clip_td_target and self.reward_range is not None:
            offset = self.reward_offset if self.reward_centering > 0 and self.reward_offset is not None else 0.0
            low, high = ((r - offset) / (1.0 - self.gamma) for r in self.reward_range)
            next_q = next_q.clamp(low, high)
        return rewards + (1 - dones) * discounts * next_q

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's exploration (uniform warm-up, then policy + noise), plus per-agent epsilon-random actions.

        :param learning_starts: Number of warm-up steps.
        :param action_noise: Action noise.
        :param n_envs: Number of envs.
        :return: The action for the env and the scaled action for the replay buffer.
        """
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if self.epsilon > 0 and self.num_timesteps >= learning_starts:
            layout = self.joint_layout
            shape = (n_envs, layout.n_agents, layout.agent_action_dim)
            if self.epsilon_hold == "step":
                replace, uniform = self._epsilon_rng.random(shape[:2]) < self.epsilon, None
            else:
                replace, uniform = self._held_epsilon_now(shape)
            if replace.any():
                if uniform is None:  # drawn only when used: the paper's runs keep their random stream
                    uniform = self._epsilon_rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
                scaled = np.array(buffer_action, dtype=np.float32).reshape(shape)
                scaled[replace] = uniform[replace]
                buffer_action = scaled.reshape(n_envs, layout.action_dim)
                action = self.policy.unscale_action(buffer_action)
        if self.counterfactual_actions > 0:
            self._pending_counterfactuals = self._simulate_counterfactuals(np.asarray(buffer_action))
        return action, buffer_action

    def _simulate_counterfactuals(self, buffer_action: np.ndarray) -> tuple[np.ndarray, ...]:
        """``counterfactual_actions`` perturbations of ``buffer_action`` (n_envs, action_dim) in [-1, 1] and what
        the env says each would do from its present state: (actions (n, k, d), next obs, rewards, terminations)."""
        n, dim = buffer_action.shape
        noise = self._counterfactual_rng.standard_normal((n, self.counterfactual_actions, dim))
        actions = np.clip(buffer_action[:, None, :] + self.counterfactual_noise * noise, -1.0, 1.0).astype(np.float32)
        env_actions = self.policy.unscale_action(actions.reshape(-1, dim)).reshape(actions.shape)
        next_obs, rewards, terminated = self.env.simulate_actions(env_actions)  # type: ignore[union-attr]
        return actions, np.asarray(next_obs), np.asarray(rewards), np.asarray(terminated)

    def _draw_epsilon(self, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        rng = self._epsilon_rng
        replace = rng.random(shape[:2]) < self.epsilon
        return replace, rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)

    def _held_epsilon_now(self, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """``epsilon_hold="episode"``: this episode's choice (drawn at the first call, then by
        :meth:`_redraw_held_epsilon` as episodes end)."""
        if self._held_epsilon is None or self._held_epsilon[1].shape != shape:
            self._held_epsilon = self._draw_epsilon(shape)
        return self._held_epsilon

    def _redraw_held_epsilon(self, dones: np.ndarray) -> None:
        """A fresh held choice for the envs whose episode ended (``dones``, (n_envs,))."""
        rows = np.asarray(dones, dtype=bool)
        if self._held_epsilon is not None and rows.any():
            fresh = self._draw_epsilon(self._held_epsilon[1].shape)
            self._held_epsilon[0][rows], self._held_epsilon[1][rows] = fresh[0][rows], fresh[1][rows]

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:  # noqa: ANN001
        if self.epsilon_hold == "episode":
            self._redraw_held_epsilon(dones)
        if self._pending_counterfactuals is not None:
            actions, next_obs, rewards, terminated = self._pending_counterfactuals
            self._pending_counterfactuals = None
            no_timeouts = [{} for _ in range(actions.shape[0])]  # a termination is one: nothing to bootstrap past
            for k in range(actions.shape[1]):  # from the state before this step (self._last_obs)
                replay_buffer.add(self._last_obs, next_obs[:, k], actions[:, k], rewards[:, k], terminated[:, k],
                                  no_timeouts)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def learn(
        self: SelfHCMIXDDPG,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHCMIXDDPG:
        """Train the model (see :meth:`stable_baselines3.common.base_class.BaseAlgorithm.learn`).

        :param total_timesteps: Number of env steps to train for.
        :param callback: Callback(s) called at every step.
        :param log_interval: Log every ``log_interval`` episodes.
        :param tb_log_name: Name of the tensorboard run (default: the class name).
        :param reset_num_timesteps: Whether to reset the timestep counter (False to continue a run).
        :param progress_bar: Display a progress bar (tqdm + rich).
        :return: The trained model.
        """
        self._check_counterfactual_env()
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _check_counterfactual_env(self) -> None:
        """With ``counterfactual_actions``: a clear error for an env that cannot simulate them, before any step."""
        if self.counterfactual_actions == 0 or self.env is None:
            return
        if self._vec_normalize_env is not None:
            raise ValueError("counterfactual_actions > 0 needs an env without VecNormalize (the simulated "
                             "observations and rewards are not normalized)")
        if not callable(getattr(self.env, "simulate_actions", None)):
            raise ValueError(f"counterfactual_actions={self.counterfactual_actions} needs an env with "
                             f"simulate_actions(actions) (e.g. env.AeBSVecEnv), got {_env_name(self.env)}")

    # ------------------------------------------------------------------ decentralised execution
    def export_actor(
        self, path: str | pathlib.Path | io.BufferedIOBase, agent: int = 0, method: str = "script"
    ) -> None:
        """Export one agent's actor as a standalone TorchScript file (see :func:`sb3_hcmix.hcmix.export.export_actor`).

        :param path: Output file.
        :param agent: Agent index in [0, n_agents).
        :param method: ``"script"`` (torch.jit.script), ``"trace"`` (torch.jit.trace) or ``"export"`` (torch.export).
        """
        export.export_actor(self, path, agent=agent, method=method)


def _counterfactual_generator(seed: int | None) -> np.random.Generator:
    """The perturbations' own generator: seeded apart from the epsilon draws, so that switching
    ``counterfactual_actions`` on leaves every other random stream of a seeded run as it was."""
    return np.random.default_rng(None if seed is None else [int(seed), 1])


def _check_counterfactuals(n_actions: Any, noise: Any, n_steps: Any, optimize_memory_usage: Any) -> None:
    """ValueError naming the argument for a bad counterfactual setting, or one the replay cannot hold."""
    if isinstance(n_actions, bool) or not isinstance(n_actions, (int, np.integer)) or n_actions < 0:
        raise ValueError(f"counterfactual_actions must be an integer >= 0 (0: off), got {n_actions!r}")
    if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"counterfactual_noise must be a finite number > 0, got {noise!r}")
    if n_actions > 0 and n_steps != 1:
        # an n-step return runs along the buffer's order, which the extra transitions would cut into
        raise ValueError(f"counterfactual_actions > 0 needs n_steps=1, got n_steps={n_steps!r}")
    if n_actions > 0 and optimize_memory_usage:
        # that buffer reads a transition's next observation from the next slot
        raise ValueError("counterfactual_actions > 0 needs optimize_memory_usage=False")


#: How long an epsilon-random action lasts (``epsilon_hold``).
EPSILON_HOLDS = ("step", "episode")


def _check_exploration_and_stabilizers(epsilon: float, action_noise_sigma: float, max_grad_norm: float | None,
                                       reward_centering: float) -> None:
    """ValueError naming the argument for a value SB3 would accept and misuse later."""
    if not 0.0 <= float(epsilon) <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
    if action_noise_sigma < 0:
        raise ValueError(f"action_noise_sigma must be >= 0, got {action_noise_sigma!r}")
    if max_grad_norm is not None and not (
        isinstance(max_grad_norm, (int, float)) and not isinstance(max_grad_norm, bool) and max_grad_norm > 0
        and np.isfinite(max_grad_norm)
    ):
        raise ValueError(f"max_grad_norm must be a finite number > 0 or None, got {max_grad_norm!r}")
    if isinstance(reward_centering, bool) or not isinstance(reward_centering, (int, float)) or not (
        0.0 <= reward_centering <= 1.0
    ):
        raise ValueError(f"reward_centering must be a step size in [0, 1] (0: off), got {reward_centering!r}")


def _check_behaviour_cloning(bc_coef: Any, bc_q_filter: Any) -> None:
    """ValueError/TypeError naming the argument for a bad behaviour-cloning setting."""
    if isinstance(bc_coef, str):
        learning_rate_schedule(bc_coef, "bc_coef")  # raises on a malformed "lin_" string
        if not bc_coef.startswith("lin_"):
            raise ValueError(f"bc_coef must be a float >= 0 or 'lin_<value>', got {bc_coef!r}")
    elif isinstance(bc_coef, bool) or not isinstance(bc_coef, (int, float)) or not (
        np.isfinite(bc_coef) and bc_coef >= 0
    ):
        raise ValueError(f"bc_coef must be a float >= 0 or 'lin_<value>', got {bc_coef!r}")
    if not isinstance(bc_q_filter, bool):
        raise TypeError(f"bc_q_filter must be a bool, got {bc_q_filter!r}")


def _check_td3_options(policy_delay: int, target_policy_noise: float, target_noise_clip: float) -> None:
    """ValueError naming the argument for TD3's options out of range (SB3 takes them unchecked)."""
    if isinstance(policy_delay, bool) or not isinstance(policy_delay, int) or policy_delay < 1:
        raise ValueError(f"policy_delay must be an integer >= 1, got {policy_delay!r}")
    for name, value in (("target_policy_noise", target_policy_noise), ("target_noise_clip", target_noise_clip)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def _mixer_in_policy_kwargs(policy_kwargs: dict[str, Any] | None, mixer: str | None, mixer_class: type[Mixer] | None,
                            mixer_kwargs: dict[str, Any] | None, default_mixer: str) -> dict[str, Any]:
    """A copy of ``policy_kwargs`` (the caller's dict is never changed) holding the mixer arguments of the algorithm,
    where the policy (and a saved model) reads them: a name (``default_mixer`` when none is given) or a class."""
    policy_kwargs = dict(policy_kwargs or {})
    for key, value in (("mixer", mixer), ("mixer_class", mixer_class), ("mixer_kwargs", mixer_kwargs)):
        if value is not None:
            if policy_kwargs.get(key) is not None and policy_kwargs[key] != value:
                raise ValueError(f"{key}={value!r} conflicts with policy_kwargs[{key!r}]={policy_kwargs[key]!r}")
            policy_kwargs[key] = value
    if policy_kwargs.get("mixer_class") is not None:
        check_mixer_class(policy_kwargs["mixer_class"])
        if policy_kwargs.get("mixer") is not None:
            raise ValueError(f"pass mixer (a name) or mixer_class, not both: got mixer={policy_kwargs['mixer']!r} "
                             f"and mixer_class={policy_kwargs['mixer_class'].__name__}")
        policy_kwargs["mixer"] = None
        return policy_kwargs
    policy_kwargs.pop("mixer_class", None)
    name = policy_kwargs.get("mixer")
    policy_kwargs["mixer"] = check_mixer_name(default_mixer if name is None else name)
    return policy_kwargs


def _polyak_update_foreach(params: list[th.Tensor], target_params: list[th.Tensor], tau: float) -> None:
    """SB3's :func:`polyak_update` (target = (1 - tau) * target + tau * param, the same two ops in the same order, so
    bitwise the same result) with one multi-tensor kernel per op instead of two kernel launches per tensor."""
    if len(params) != len(target_params):
        raise ValueError(f"{len(params)} parameters but {len(target_params)} target parameters")
    with th.no_grad():
        th._foreach_mul_(target_params, 1 - tau)
        th._foreach_add_(target_params, params, alpha=tau)


def _env_name(venv: Any) -> str:
    """A readable name of the (first) env inside a VecEnv, for error messages."""
    envs = getattr(venv, "envs", None)
    inner = envs[0] if envs else venv
    return type(getattr(inner, "unwrapped", inner)).__name__


def _check_action_space(env: Any) -> None:
    """Raise a clear TypeError for non-Box action spaces (SB3 only asserts)."""
    if env is None or isinstance(env, str):
        return
    space = getattr(env, "action_space", None)
    if callable(space) and not isinstance(space, spaces.Space):  # PettingZoo: action_space(agent) is a method
        raise TypeError(
            f"HCMIXDDPG needs one joint Gymnasium env, got the multi-agent env {type(env).__name__} (its action_space "
            "is a method of the agent): wrap a PettingZoo ParallelEnv in sb3_hcmix.wrappers.ParallelJointEnv"
        )
    if space is not None and not isinstance(space, spaces.Box):
        raise TypeError(f"HCMIXDDPG needs a continuous Box action space (the joint action in [-1, 1]), got {space}")


class QMIXDDPG(HCMIXDDPG):
    """QMIX-DDPG: :class:`HCMIXDDPG` with the QMIX mixer (no hypergraph convolution) by default."""

    default_mixer: ClassVar[str] = "qmix"


class VDNDDPG(HCMIXDDPG):
    """VDN-DDPG: :class:`HCMIXDDPG` with the sum mixer by default."""

    default_mixer: ClassVar[str] = "vdn"
