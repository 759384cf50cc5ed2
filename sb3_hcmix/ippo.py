"""IPPO: stock SB3 :class:`~stable_baselines3.PPO` with parameter sharing through SuperSuit, on any PettingZoo env.

The standard SB3 multi-agent recipe (PettingZoo's SB3 tutorial; Yu et al. 2022, "The surprising effectiveness of PPO
in cooperative multi-agent games"): :class:`~sb3_hcmix.vec_env.SuperSuitVecEnv` exposes every agent of every env
copy as its own vector-env slot, and one actor-critic acts on, and learns from, all of them. Every agent acts on its
own observation; with a shared team reward (every agent gets the same reward) it is the cooperative IPPO baseline.
Nothing here knows the AeBS problem: :func:`experiments.algorithms.build_model` builds it on
:class:`env.MultiAeBSParallelEnv`.

Counting, as for IDDPG (:mod:`sb3_hcmix.iddpg`): SB3 counts one timestep per *slot*, so one vector step of
``n_copies`` copies with M agents advances ``model.num_timesteps`` by ``n_copies * M``. ``n_steps`` is per slot,
i.e. vector steps (env steps of each copy) per rollout, and a rollout holds ``n_steps * n_copies * M`` transitions,
which ``batch_size`` divides into minibatches.

Truncation: the adapter sets ``TimeLimit.truncated`` and ``terminal_observation``, so PPO bootstraps the value of an
episode cut by a time limit instead of treating its end as terminal.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.env import ParallelEnv
from stable_baselines3 import PPO

from sb3_hcmix.vec_env import make_shared_policy_env, make_shared_policy_model


def make_ippo(
    parallel_env: ParallelEnv,
    n_copies: int = 1,
    seed: int | None = None,
    *,
    policy: str | type = "MlpPolicy",
    **ppo_kwargs: Any,
) -> PPO:
    """An IPPO agent in one call: stock SB3 ``PPO`` on ``n_copies`` copies of ``parallel_env``, one slot per agent.

    Defaults: SB3's PPO hyperparameters, except ``policy_kwargs={"net_arch": [64, 64]}``. SB3's ``n_steps=2048``
    is per slot: on many agents and copies a rollout gets large, so size ``n_steps`` (e.g. one episode) and
    ``batch_size`` to the task (``experiments.algorithms.resolve_preset("ippo")`` has the AeBS values).

    Args:
        parallel_env: a PettingZoo ``ParallelEnv`` whose agents share one observation and one action space (Box
            actions; SuperSuit pads nothing); copied ``n_copies`` times by SuperSuit.
        n_copies: independent env copies (>= 1); ``model.get_env().num_envs == n_copies * n_agents``.
        seed: seeds SB3 (python, numpy, torch, action space) and the env copies (``seed + c``); same seed, same run.
        policy: SB3 policy (default ``"MlpPolicy"``).
        **ppo_kwargs: further keyword arguments of :class:`stable_baselines3.PPO`.

    Returns:
        The untrained model; ``model.learn(total_timesteps)`` counts agent slots (module docstring).
    """
    return make_shared_policy_model(PPO, make_shared_policy_env(parallel_env, n_copies, seed), seed, policy=policy,
                                    **ppo_kwargs)
