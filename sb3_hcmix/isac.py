"""ISAC: stock SB3 :class:`~stable_baselines3.SAC` with parameter sharing through SuperSuit, on any PettingZoo env.

The SAC counterpart of IDDPG (:mod:`sb3_hcmix.iddpg`) and IPPO (:mod:`sb3_hcmix.ippo`):
:class:`~sb3_hcmix.vec_env.SuperSuitVecEnv` exposes every agent of every env copy as its own vector-env slot, and one
squashed-Gaussian actor and one twin critic act on, and learn from, all of them. Every agent acts on its own
observation and learns from its own reward (the team reward, on a cooperative env); nothing mixes the agents' values.
It explores with its own stochastic policy and an entropy bonus, so it takes no action noise. Nothing here knows the
AeBS problem: :func:`experiments.algorithms.build_model` builds it on :class:`env.MultiAeBSParallelEnv`.

Counting, as for IDDPG: SB3 counts one timestep per *slot*, so one vector step of ``n_copies`` copies with M agents
advances ``model.num_timesteps`` by ``n_copies * M``; ``learning_starts``, ``buffer_size`` and ``total_timesteps``
are in those units, and ``train_freq`` in vector steps.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.env import ParallelEnv
from stable_baselines3 import SAC

from sb3_hcmix.vec_env import make_shared_policy_env, make_shared_policy_model


def make_isac(
    parallel_env: ParallelEnv,
    n_copies: int = 1,
    seed: int | None = None,
    *,
    policy: str | type = "MlpPolicy",
    **sac_kwargs: Any,
) -> SAC:
    """An ISAC agent in one call: stock SB3 ``SAC`` on ``n_copies`` copies of ``parallel_env``, one slot per agent.

    Defaults: SB3's SAC hyperparameters, except ``policy_kwargs={"net_arch": [64, 64]}`` (the widths of every learner
    here). Any ``sac_kwargs`` (``learning_rate``, ``buffer_size``, ``batch_size``, ``tau``, ``ent_coef``,
    ``learning_starts``, ``policy_kwargs``, ``verbose`` ...) override them.

    Args:
        parallel_env: a PettingZoo ``ParallelEnv`` whose agents share one observation and one (Box) action space;
            copied ``n_copies`` times by SuperSuit.
        n_copies: independent env copies (>= 1); ``model.get_env().num_envs == n_copies * n_agents``.
        seed: seeds SB3 (python, numpy, torch, action space) and the env copies (``seed + c``); same seed, same run.
        policy: SB3 policy (default ``"MlpPolicy"``).
        **sac_kwargs: further keyword arguments of :class:`stable_baselines3.SAC`.

    Returns:
        The untrained model; ``model.learn(total_timesteps)`` counts agent slots (module docstring).
    """
    if "action_noise" in sac_kwargs:
        raise ValueError("action_noise does not apply to ISAC (it explores with its own stochastic policy)")
    return make_shared_policy_model(SAC, make_shared_policy_env(parallel_env, n_copies, seed), seed, policy=policy,
                                    **sac_kwargs)
