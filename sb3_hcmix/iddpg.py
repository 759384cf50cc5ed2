"""IDDPG: independent DDPG agents with one shared actor and critic (ALGORITHMS.md, the paper's IDDPG baseline).

Stock SB3 :class:`~stable_baselines3.DDPG` trains on :class:`~sb3_hcmix.vec_env.SuperSuitVecEnv`, which exposes each
agent of a PettingZoo ``ParallelEnv`` as its own vector-env slot: every agent acts on its own observation (nothing
is appended; on :class:`env.MultiAeBSParallelEnv` the observation starts with the agent's own position, which tells
the agents apart) and learns from its own reward (the team reward, on a cooperative env), and all agents'
transitions feed one replay buffer, one actor and one critic (parameter sharing). Nothing mixes the agents' values:
that is what separates IDDPG from VDN/QMIX/HCMIX-DDPG. Nothing here knows the AeBS problem:
:func:`experiments.algorithms.build_model` builds it on :class:`env.MultiAeBSParallelEnv`.

Counting: SB3 counts one timestep per *slot*, so one environment step of ``n_copies`` copies with M agents advances
``model.num_timesteps`` by ``n_copies * M``; ``learning_starts``, ``train_freq`` (in steps: one vector step) and
``total_timesteps`` are in those units. With ``train_freq=1, gradient_steps=1`` the agent makes one gradient step per
``n_copies * M`` stored transitions.

Evaluation: do not use SB3's ``evaluate_policy`` / ``VecMonitor`` (they count each agent slot as an episode); on the
AeBS env use :func:`env.evaluation.evaluate_deployment_policy`, which accepts the IDDPG model directly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3 import DDPG
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

from sb3_hcmix.vec_env import make_shared_policy_env, make_shared_policy_model

#: Std of the Gaussian exploration noise added to the [-1, 1] actions (SB3's DDPG has none by default).
DEFAULT_ACTION_NOISE_SIGMA = 0.1


def make_iddpg(
    parallel_env: ParallelEnv,
    n_copies: int = 1,
    seed: int | None = None,
    *,
    action_noise_sigma: float | None = DEFAULT_ACTION_NOISE_SIGMA,
    policy: str | type = "MlpPolicy",
    **ddpg_kwargs: Any,
) -> DDPG:
    """An IDDPG agent in one call: stock SB3 ``DDPG`` on ``n_copies`` copies of ``parallel_env``, one slot per agent.

    Defaults: SB3's DDPG hyperparameters, except ``policy_kwargs={"net_arch": [64, 64]}`` (paper Table 2) and
    Gaussian exploration noise N(0, ``action_noise_sigma``^2) drawn independently for every agent slot
    (``VectorizedActionNoise``: one shared noise vector would move all agents in lockstep). Any ``ddpg_kwargs``
    (``learning_rate``, ``buffer_size``, ``batch_size``, ``tau``, ``learning_starts``, ``action_noise``,
    ``policy_kwargs``, ``verbose`` ...) override them.

    Args:
        parallel_env: a PettingZoo ``ParallelEnv`` whose agents share one observation and one (Box) action space;
            copied ``n_copies`` times by SuperSuit.
        n_copies: independent env copies (>= 1); ``model.get_env().num_envs == n_copies * n_agents``.
        seed: seeds SB3 (python, numpy, torch, action space) and the env copies (``seed + c``); same seed, same run.
        action_noise_sigma: exploration noise std on the [-1, 1] action scale; ``None`` or 0 for none. Ignored
            when ``action_noise`` is passed explicitly.
        policy: SB3 policy (default ``"MlpPolicy"``).
        **ddpg_kwargs: further keyword arguments of :class:`stable_baselines3.DDPG`.

    Returns:
        The untrained model; call ``model.learn(total_timesteps)`` (timesteps count agent slots, see module doc).
    """
    venv = make_shared_policy_env(parallel_env, n_copies, seed)
    if "action_noise" not in ddpg_kwargs and action_noise_sigma:
        if action_noise_sigma < 0 or not np.isfinite(action_noise_sigma):
            raise ValueError(f"action_noise_sigma must be a finite number >= 0, got {action_noise_sigma!r}")
        n_act = int(np.prod(venv.action_space.shape))
        base = NormalActionNoise(mean=np.zeros(n_act), sigma=np.full(n_act, float(action_noise_sigma)))
        ddpg_kwargs["action_noise"] = VectorizedActionNoise(base, n_envs=venv.num_envs)
    return make_shared_policy_model(DDPG, venv, seed, policy=policy, **ddpg_kwargs)


def iddpg_actions(model: Any, agent_observations: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """Actions (M, 2) of a shared per-agent policy for the stacked observations (M, obs_dim) of one env.

    This is how a trained IDDPG (or IPPO) model acts in a single ``ParallelEnv``: one batched ``predict`` over the
    agents, row m = agent ``possible_agents[m]``.
    """
    obs = np.asarray(agent_observations, dtype=np.float32)
    if obs.ndim != 2:
        raise ValueError(f"agent_observations must have shape (M, obs_dim), got {obs.shape}")
    actions, _ = model.predict(obs, deterministic=deterministic)
    return np.asarray(actions).reshape(obs.shape[0], -1)
