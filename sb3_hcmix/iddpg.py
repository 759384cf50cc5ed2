"""IDDPG: independent DDPG agents with one shared actor and critic (ALGORITHMS.md, the paper's IDDPG baseline).

Stock SB3 :class:`~stable_baselines3.DDPG` trains on :class:`~sb3_hcmix.vec_env.SuperSuitVecEnv`, which exposes each
agent of :class:`env.MultiAeBSParallelEnv` as its own vector-env slot: every agent acts on its own observation
o_m (no agent id is appended; o_m starts with the agent's own position, which tells the agents apart) and learns from
the shared team reward, and all agents' transitions feed one replay buffer, one actor and one critic (parameter
sharing). Nothing mixes the agents' values: that is what separates IDDPG from VDN/QMIX/HCMIX-DDPG.

Counting: SB3 counts one timestep per *slot*, so one environment step of ``n_envs`` copies with M agents advances
``model.num_timesteps`` by ``n_envs * M``; ``learning_starts``, ``train_freq`` (in steps: one vector step) and
``total_timesteps`` are in those units. With ``train_freq=1, gradient_steps=1`` the agent makes one gradient step per
``n_envs * M`` stored transitions.

Evaluation: do not use SB3's ``evaluate_policy`` / ``VecMonitor`` (they count each agent slot as an episode); use
:func:`env.evaluation.evaluate_deployment_policy`, which accepts the IDDPG model directly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

from env import AeBSConfig, MultiAeBSParallelEnv
from sb3_hcmix.vec_env import SuperSuitVecEnv

#: Paper Table 2: actor and critic with hidden layers [64, 64] (ReLU, SB3's default activation).
DEFAULT_NET_ARCH: tuple[int, ...] = (64, 64)
#: Std of the Gaussian exploration noise added to the [-1, 1] actions (SB3's DDPG has none by default).
DEFAULT_ACTION_NOISE_SIGMA = 0.1


def _check_n_envs(n_envs: object) -> int:
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be an int >= 1, got {n_envs!r}")
    return int(n_envs)


def make_iddpg_env(
    config: AeBSConfig | None = None,
    n_envs: int = 1,
    seed: int | None = None,
    render_mode: str | None = None,
) -> SuperSuitVecEnv:
    """The IDDPG training env: ``n_envs`` copies of ``MultiAeBSParallelEnv(config)``, one vector slot per agent.

    Args:
        config: the scenario (default ``AeBSConfig()``).
        n_envs: number of independent env copies (>= 1); ``num_envs`` of the result is ``n_envs * config.n_aebs``.
        seed: if given, copy c is reset with ``seed + c`` at the first reset; if None, every copy gets its own
            OS-entropy seed (never identical episodes).
        render_mode: passed to the PettingZoo env (``None``, ``"rgb_array"``, ``"human"``).

    Returns:
        The :class:`~sb3_hcmix.vec_env.SuperSuitVecEnv`, not reset yet.
    """
    cfg = AeBSConfig() if config is None else config
    if not isinstance(cfg, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(cfg).__name__}")
    venv = SuperSuitVecEnv(MultiAeBSParallelEnv(cfg, render_mode=render_mode), n_copies=_check_n_envs(n_envs))
    if seed is not None:
        venv.seed(seed)
    return venv


def make_iddpg(
    config: AeBSConfig | None = None,
    n_envs: int = 1,
    seed: int | None = None,
    *,
    action_noise_sigma: float | None = DEFAULT_ACTION_NOISE_SIGMA,
    policy: str | type = "MlpPolicy",
    **ddpg_kwargs: Any,
) -> DDPG:
    """An IDDPG agent in one call: stock SB3 ``DDPG`` on :func:`make_iddpg_env` ``(config, n_envs, seed)``.

    Defaults: SB3's DDPG hyperparameters, except ``policy_kwargs={"net_arch": [64, 64]}`` (paper Table 2) and
    Gaussian exploration noise N(0, ``action_noise_sigma``^2) drawn independently for every agent slot
    (``VectorizedActionNoise``: one shared noise vector would move all agents in lockstep). Any ``ddpg_kwargs``
    (``learning_rate``, ``buffer_size``, ``batch_size``, ``tau``, ``learning_starts``, ``action_noise``,
    ``policy_kwargs``, ``verbose`` ...) override them.

    Args:
        config: the scenario (default ``AeBSConfig()``).
        n_envs: env copies; ``model.get_env().num_envs == n_envs * config.n_aebs``.
        seed: seeds SB3 (python, numpy, torch, action space) and the env copies (``seed + c``); same seed, same run.
        action_noise_sigma: exploration noise std on the [-1, 1] action scale; ``None`` or 0 for none. Ignored
            when ``action_noise`` is passed explicitly.
        policy: SB3 policy (default ``"MlpPolicy"``).
        **ddpg_kwargs: further keyword arguments of :class:`stable_baselines3.DDPG`.

    Returns:
        The untrained model; call ``model.learn(total_timesteps)`` (timesteps count agent slots, see module doc).
    """
    cfg = AeBSConfig() if config is None else config
    venv = make_iddpg_env(cfg, n_envs=n_envs, seed=seed)
    if "action_noise" not in ddpg_kwargs and action_noise_sigma:
        if action_noise_sigma < 0 or not np.isfinite(action_noise_sigma):
            raise ValueError(f"action_noise_sigma must be a finite number >= 0, got {action_noise_sigma!r}")
        n_act = int(np.prod(venv.action_space.shape))
        base = NormalActionNoise(mean=np.zeros(n_act), sigma=np.full(n_act, float(action_noise_sigma)))
        ddpg_kwargs["action_noise"] = VectorizedActionNoise(base, n_envs=venv.num_envs)
    policy_kwargs = dict(ddpg_kwargs.pop("policy_kwargs", None) or {})
    policy_kwargs.setdefault("net_arch", list(DEFAULT_NET_ARCH))
    return DDPG(policy, venv, seed=seed, policy_kwargs=policy_kwargs, **ddpg_kwargs)


def iddpg_actions(model: Any, agent_observations: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """Actions (M, 2) of a shared per-agent policy for the stacked observations (M, obs_dim) of one env.

    This is how a trained IDDPG model acts in a single :class:`env.MultiAeBSParallelEnv`: one batched
    ``predict`` over the agents, row m = agent ``possible_agents[m]``.
    """
    obs = np.asarray(agent_observations, dtype=np.float32)
    if obs.ndim != 2:
        raise ValueError(f"agent_observations must have shape (M, obs_dim), got {obs.shape}")
    actions, _ = model.predict(obs, deterministic=deterministic)
    return np.asarray(actions).reshape(obs.shape[0], -1)
