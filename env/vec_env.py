"""``AeBSVecEnv``: n copies of the AeBS joint env as one SB3 ``VecEnv``, stepped by one vectorized call.

SB3's ``DummyVecEnv`` steps its envs one after the other in Python; at the default sizes that loop, not the physics,
is most of an env step. :class:`AeBSVecEnv` holds the copies in one :class:`env.simulator.BatchedAeBSSimulator`
(positions (n, M, 2), UEs (n, U, 2), ...), so a step is one call of the batched physics for all copies.

It is exactly ``DummyVecEnv([MultiAeBSJointEnv(config)] * n)``: the same seeding (``seed(s)`` gives copy c the seed
``s + c`` at the next reset; unseeded copies draw from OS entropy), the same reset options per copy
(``set_options({"ue_xy": ...})``), the same observations, rewards (float32), dones, infos (with
``TimeLimit.truncated`` and ``terminal_observation``), ``reset_infos`` and auto-reset, bit for bit (tested). It has
no per-copy env objects: ``get_attr`` answers for the simulation state (``aebs_xy``, ``ue_xy``, ``tx_power_w``, per
copy) and for what all copies share (``config``, ``joint_layout``, ``render_mode``, the spaces); ``env_method`` and
``set_attr`` raise ``AttributeError``. It does not render. :meth:`AeBSVecEnv.simulate_actions` says what other
actions would do from the present states without changing them (the counterfactual query of HCMIX-DDPG). Wrap it
in SB3's ``VecMonitor`` for episode statistics (:func:`experiments.algorithms.build_model` does).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from env import AeBSConfig
from env.joint_env import joint_layout, joint_spaces
from env.simulator import BatchedAeBSSimulator, reset_ue_layout, validate_actions

#: Attributes with one value per copy (read from the batched simulation).
_PER_COPY_ATTRS = ("aebs_xy", "ue_xy", "tx_power_w", "site_xy")  # site_xy: None per copy without a site hint
#: Attributes all copies share.
_SHARED_ATTRS = ("config", "joint_layout", "render_mode", "observation_space", "action_space")


class AeBSVecEnv(VecEnv):
    """``n_envs`` copies of :class:`env.MultiAeBSJointEnv` in one batched simulation (module docstring).

    Args:
        config: the scenario of every copy (default: :class:`env.AeBSConfig` defaults).
        n_envs: number of copies (>= 1).
    """

    render_mode = None

    def __init__(self, config: AeBSConfig | None = None, n_envs: int = 1) -> None:
        self.config = AeBSConfig() if config is None else config
        if not isinstance(self.config, AeBSConfig):
            raise TypeError(f"config must be an AeBSConfig, got {type(self.config).__name__}")
        self.sim = BatchedAeBSSimulator(self.config, n_envs)
        observation_space, action_space = joint_spaces(self.config)
        super().__init__(self.sim.n_envs, observation_space, action_space)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._actions: np.ndarray | None = None
        self._shadow: BatchedAeBSSimulator | None = None  #: the copies simulate_actions steps (built on first use)

    @property
    def joint_layout(self) -> dict[str, int]:
        """The joint layout of every copy (as :attr:`env.MultiAeBSJointEnv.joint_layout`)."""
        return joint_layout(self.config)

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        for c in range(self.num_envs):
            seed = self._seeds[c]
            if seed is not None:
                self._rngs[c] = seeding.np_random(seed)[0]
            elif self._rngs[c] is None:  # as gymnasium.Env.np_random: OS entropy when never seeded
                self._rngs[c] = seeding.np_random()[0]
        # options are checked before anything changes, as in MultiAeBSJointEnv.reset
        ue_xys = [reset_ue_layout(self.config, self._options[c] or None) for c in range(self.num_envs)]
        self.sim.reset(np.arange(self.num_envs), list(self._rngs), ue_xys)
        self.reset_infos = self.sim.infos()
        self._reset_seeds()
        self._reset_options()
        return self.sim.joint_observation()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        if self.sim.metrics is None:
            raise RuntimeError("step() called before reset()")
        actions = self._check_actions(self._actions)
        self._actions = None
        outcome = self.sim.step(actions)
        obs = self.sim.joint_observation()
        rewards = outcome.reward.astype(np.float32)
        dones = self.sim.truncated.copy()  # episodes end by the time limit only
        infos = self.sim.infos(outcome)
        for info, done in zip(infos, dones.tolist(), strict=True):
            info["TimeLimit.truncated"] = done  # truncated and not terminated
        if dones.any():
            ended = np.flatnonzero(dones)
            for c in ended.tolist():
                infos[c]["terminal_observation"] = obs[c].copy()
            self.sim.reset(ended, [self._rngs[c] for c in ended.tolist()])
            fresh_obs = self.sim.joint_observation()
            fresh_infos = self.sim.infos()
            for c in ended.tolist():
                self.reset_infos[c] = fresh_infos[c]
            obs[ended] = fresh_obs[ended]
        return obs, rewards, dones, infos

    def simulate_actions(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``k`` joint actions would do from each copy's present state, the state left as it is.

        ``actions`` (n_envs, k, 2M), checked as :meth:`step` checks them, are stepped from k copies of every copy's
        state in one batched call. Returns the next observations (n_envs, k, obs_dim) float32, the rewards
        (n_envs, k) float32 and the terminations (n_envs, k) bool (all False: episodes end by the time limit only)
        that :meth:`step` would give, bit for bit, without the auto-reset. It is the counterfactual query of
        ``HCMIXDDPG(counterfactual_actions=k)`` (docs/ALGORITHMS.md); nothing of this env, its generators
        included, changes.
        """
        if self.sim.metrics is None:
            raise RuntimeError("simulate_actions() called before reset()")
        shape = np.shape(actions)
        dim = 2 * self.config.n_aebs
        if len(shape) != 3 or shape[0] != self.num_envs or shape[2] != dim or shape[1] < 1:
            raise ValueError(f"actions must have shape ({self.num_envs}, k, {dim}) (n_envs, k >= 1, 2 * n_aebs), "
                             f"got {shape}")
        k = shape[1]
        if self._shadow is None or self._shadow.n_envs != self.num_envs * k:
            self._shadow = BatchedAeBSSimulator(self.config, self.num_envs * k)
        flat = np.reshape(actions, (self.num_envs * k, dim))
        checked = validate_actions(flat.reshape(-1, 2), flat.shape[0] * self.config.n_aebs, name="actions")
        self._shadow.load_tiled(self.sim, k)
        outcome = self._shadow.step(checked.reshape(self.num_envs * k, self.config.n_aebs, 2))
        obs = self._shadow.joint_observation().reshape(self.num_envs, k, -1)
        rewards = outcome.reward.astype(np.float32).reshape(self.num_envs, k)
        return obs, rewards, np.zeros((self.num_envs, k), dtype=bool)

    def _check_actions(self, actions: Any) -> np.ndarray:
        """(n, M, 2) float64 actions from (n, 2M): the joint env's rules (clipped; NaN/inf, complex, wrong shape:
        ``ValueError``) for every copy at once."""
        m = self.config.n_aebs
        shape = np.shape(actions)
        if shape != (self.num_envs, 2 * m):
            raise ValueError(f"actions must have shape ({self.num_envs}, {2 * m}) (n_envs, 2 * n_aebs), got {shape}")
        flat = validate_actions(np.reshape(actions, (self.num_envs * m, 2)), self.num_envs * m, name="actions")
        return flat.reshape(self.num_envs, m, 2)

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        copies = self._indices(indices)
        if attr_name in _PER_COPY_ATTRS:
            values = getattr(self.sim, attr_name)
            return [None if values is None else values[c].copy() for c in copies]
        if attr_name in _SHARED_ATTRS:
            value = getattr(self, attr_name)
            return [value for _ in copies]
        raise AttributeError(
            f"AeBSVecEnv has no per-copy attribute {attr_name!r}: per copy {list(_PER_COPY_ATTRS)}, shared "
            f"{list(_SHARED_ATTRS)}"
        )

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"AeBSVecEnv has no per-copy env objects: cannot set {attr_name!r}")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise AttributeError(
            f"AeBSVecEnv has no per-copy env objects: cannot call {method_name!r} (use DummyVecEnv of "
            "MultiAeBSJointEnv for that)"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            indices = [int(indices)]
        out = [int(i) for i in indices]
        bad = [i for i in out if not 0 <= i < self.num_envs]
        if bad:
            raise IndexError(f"indices {bad} out of range for {self.num_envs} copies")
        return out


def make_aebs_vec_env(config: AeBSConfig, n_envs: int = 1, seed: int | None = None) -> VecMonitor:
    """``VecMonitor(AeBSVecEnv(config, n_envs))`` seeded like SB3's ``make_vec_env(..., seed=seed)`` (copy c gets
    ``seed + c`` at the first reset): the training env of every joint learner in :func:`experiments.algorithms.build_model`.
    """
    venv = AeBSVecEnv(config, n_envs)
    if seed is not None:
        venv.seed(seed)
    return VecMonitor(venv)
