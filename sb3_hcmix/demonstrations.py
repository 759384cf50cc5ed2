"""Demonstrations: transitions of any policy callable in an off-policy model's replay buffer (DDPGfD, Nair et al. 2018).

:func:`fill_replay_buffer` steps a model's own (vectorized) env with a callable ``policy(obs) -> action`` and stores
every transition exactly as ``learn()`` stores its own: the action scaled to [-1, 1], the terminal observation of an
episode that ended, the time-limit flag, the unnormalized observation and reward under ``VecNormalize``. It works
with any Stable-Baselines3 off-policy model (DDPG, TD3, SAC, the IDDPG of :mod:`sb3_hcmix.iddpg`, HCMIX/QMIX/VDN-DDPG).
:meth:`sb3_hcmix.HCMIXDDPG.add_demonstrations` also keeps them apart for its behaviour-cloning term.

The demonstration steps do not count as training steps (``num_timesteps`` is unchanged).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

#: ``policy(observations) -> actions``: (n_envs, *obs_shape) -> (n_envs, *action_shape), in the env's action units.
DemonstrationPolicy = Callable[[np.ndarray], np.ndarray]


def _check_actions(actions: Any, action_space: spaces.Box, n_envs: int) -> np.ndarray:
    shape = (n_envs, *action_space.shape)
    try:
        actions = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"policy must return an array of actions of shape {shape}, got {type(actions).__name__}") from None
    if actions.shape != shape:
        raise ValueError(f"policy must return actions of shape {shape} (n_envs, *action_space.shape), "
                         f"got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ValueError("policy returned a non-finite action")
    low, high = action_space.low, action_space.high
    if (actions < low - 1e-6).any() or (actions > high + 1e-6).any():
        raise ValueError(f"policy returned actions outside the action space [{low.min()}, {high.max()}]: "
                         f"min {actions.min():.4g}, max {actions.max():.4g}")
    return np.clip(actions, low, high)  # only float rounding is left to clip


def check_n_steps(n_steps: Any) -> int:
    """``n_steps`` as an int, or a ``ValueError`` naming it unless it is a positive int."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive int, got {n_steps!r}")
    return int(n_steps)


def fill_replay_buffer(model: OffPolicyAlgorithm, policy: DemonstrationPolicy, n_steps: int,
                       replay_buffer: ReplayBuffer | None = None) -> int:
    """Store ``n_steps`` env steps of ``policy`` in the model's replay buffer (or in ``replay_buffer``).

    The model's env is reset first and stepped in whole vector steps (``ceil(n_steps / n_envs)`` of them), so a
    model with 16 copies stores a multiple of 16 transitions. The env is left mid-episode: the next ``learn()``
    resets it (``reset_num_timesteps=True``, the default).

    :param model: Any Stable-Baselines3 off-policy model with an env and a Box action space.
    :param policy: ``policy(obs)`` for the (n_envs, ...) observations of the vectorized env, returning the
        (n_envs, ...) actions in the env's action units (what ``env.step`` takes).
    :param n_steps: Number of env steps (transitions), > 0.
    :param replay_buffer: The buffer to fill (default: ``model.replay_buffer``).
    :return: The number of transitions stored.
    :raises TypeError: If ``model`` is no off-policy model or ``policy`` is not callable.
    :raises ValueError: On a model without env or buffer, a bad ``n_steps``, or actions of the wrong shape, not
        finite, or outside the action space.
    """
    if not isinstance(model, OffPolicyAlgorithm):
        raise TypeError(f"model must be a Stable-Baselines3 off-policy model (DDPG, TD3, SAC, HCMIXDDPG, ...), "
                        f"got {type(model).__name__}")
    if not callable(policy):
        raise TypeError(f"policy must be a callable obs -> action, got {type(policy).__name__}")
    n_steps = check_n_steps(n_steps)
    if model.env is None:
        raise ValueError("model has no env to collect demonstrations in: pass env= or call set_env() first")
    if not isinstance(model.action_space, spaces.Box):
        raise TypeError(f"demonstrations need a Box action space, got {model.action_space}")
    buffer = model.replay_buffer if replay_buffer is None else replay_buffer
    if buffer is None:
        raise ValueError("model has no replay buffer yet (built with _init_setup_model=False?)")
    env = model.env
    n_envs = env.num_envs
    model._last_obs = env.reset()  # type: ignore[assignment]
    if model._vec_normalize_env is not None:
        model._last_original_obs = model._vec_normalize_env.get_original_obs()
    n_vector_steps = -(-n_steps // n_envs)
    for _ in range(n_vector_steps):
        actions = _check_actions(policy(model._last_obs), model.action_space, n_envs)  # type: ignore[arg-type]
        buffer_actions = model.policy.scale_action(actions)  # in [-1, 1], as learn() stores a Box action
        new_obs, rewards, dones, infos = env.step(actions)
        model._store_transition(buffer, buffer_actions, new_obs, rewards, dones, infos)
    return n_vector_steps * n_envs


def copy_transitions(source: ReplayBuffer, target: ReplayBuffer) -> int:
    """Add every transition stored in ``source`` (oldest first) to ``target``, flags included.

    :param source: A filled :class:`ReplayBuffer` (not memory-optimized), e.g. one :func:`fill_replay_buffer` filled.
    :param target: A buffer of the same spaces and number of envs.
    :return: The number of transitions copied.
    :raises ValueError: If the two buffers hold different numbers of envs or the source is memory-optimized.
    """
    if source.n_envs != target.n_envs:
        raise ValueError(f"source holds {source.n_envs} envs per step, target {target.n_envs}")
    if getattr(source, "optimize_memory_usage", False):
        raise ValueError("source must not be memory-optimized (it stores no next observations)")
    start = source.pos if source.full else 0
    order = [(start + k) % source.buffer_size for k in range(source.size())]
    timeouts = getattr(source, "timeouts", np.zeros_like(source.dones))
    for pos in order:
        infos = [{"TimeLimit.truncated": bool(flag)} for flag in timeouts[pos]]
        target.add(source.observations[pos], source.next_observations[pos], source.actions[pos],
                   source.rewards[pos], source.dones[pos], infos)
    return len(order) * source.n_envs
