"""An SB3 ``VecEnv`` over SuperSuit's parameter-sharing vector env, with the defects of the stock path fixed.

SuperSuit turns a PettingZoo ``ParallelEnv`` with M agents into a vector env with one slot per agent
(``pettingzoo_env_to_vec_env_v1``) and concatenates n copies of it (``concat_vec_envs_v1``): n * M slots, one shared
policy. With SuperSuit 3.11, SB3 2.9, PettingZoo 1.27 and Gymnasium 1.4 the stock ``base_class="stable_baselines3"``
result has three known defects (ALGORITHMS.md) and one more found while writing this module:

1. **Seeding**: SB3 calls ``env.seed(seed)`` (``DDPG(..., seed=0)``) and ``set_options``; SuperSuit's wrapper forwards
   them to the Gymnasium vector env, which has neither, so ``AttributeError``.
2. **Time limits**: truncation is merged into ``done`` without ``info["TimeLimit.truncated"]``, so SB3's replay buffer
   stores the 50-step limit as a terminal transition and never bootstraps there.
3. **Identical copies**: ``concat_vec_envs_v1`` clones the env with cloudpickle, RNG state included; unseeded, every copy
   plays exactly the same episodes.
4. **Final-step infos overwritten**: SuperSuit's ``MarkovVectorEnv`` auto-resets after the last step and merges the
   reset's infos *over* the last step's infos (``{**step_info, **reset_info}``), so every key the env reports at both
   reset and step (here all of them: ``capacity_mbps``, ``ee_mbit_per_j``, ``hover_ee_mbit_per_j``, ``step`` ...)
   describes the *next* episode's initial state at exactly the step that ends an episode.

:class:`SuperSuitVecEnv` builds the ``base_class="gymnasium"`` concat env and adapts it to SB3's ``VecEnv`` API:
seeds and options are stored and forwarded into the next reset (copy c gets ``seed + c``), copies never seeded get
distinct seeds from an OS entropy source, ``TimeLimit.truncated = truncated and not terminated`` is set next to
SuperSuit's ``terminal_observation``, and the reset infos are kept apart (in :attr:`reset_infos`, as SB3's
``DummyVecEnv`` does) by a thin PettingZoo wrapper that nests them under a private key.

Caveat: SB3's ``evaluate_policy`` and ``VecMonitor`` treat every *slot* as an environment, so one episode of M agents
counts as M episodes (each with the same team return). Do not use them to evaluate IDDPG; use
:func:`env.evaluation.evaluate_deployment_policy`, which runs whole episodes of the PettingZoo env.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import supersuit
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

#: The networks of the shared-policy learners (IDDPG, IPPO, ISAC): hidden layers [64, 64] (paper Table 2; ReLU, SB3's
#: default activation), the widths of every learner here.
DEFAULT_NET_ARCH: tuple[int, ...] = (64, 64)

#: Key under which :class:`_NestResetInfos` hides the reset infos from SuperSuit's info merge.
_RESET_INFO_KEY = "_sb3_hcmix_reset_info"


class _NestResetInfos(BaseParallelWrapper):
    """Returns each agent's reset info as ``{_RESET_INFO_KEY: info}`` so that it cannot overwrite step infos.

    ``MarkovVectorEnv`` builds the info of an episode's last step as ``{**step_info, **reset_info}``; nesting the
    reset info turns that into ``{**step_info, _RESET_INFO_KEY: reset_info}``, which the adapter splits again.
    """

    # BaseParallelWrapper forwards unknown attributes through __getattr__, but ParallelEnv only *annotates* these,
    # and properties make the forwarding explicit for cloudpickle's clones too.
    @property
    def possible_agents(self) -> list[str]:
        return self.env.possible_agents

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def metadata(self) -> dict[str, Any]:
        return self.env.metadata

    @property
    def render_mode(self) -> str | None:
        return self.env.unwrapped.render_mode

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations, {agent: {_RESET_INFO_KEY: info} for agent, info in infos.items()}


def _entropy_seeds(n: int) -> list[int]:
    """``n`` distinct 31-bit seeds from the OS entropy source (fix of defect 3 for copies nobody seeded)."""
    seeds = np.random.SeedSequence().generate_state(n, dtype=np.uint32) >> 1
    # generate_state can repeat a value in principle; distinct copies are the point, so enforce it.
    out: list[int] = []
    for s in seeds.tolist():
        while s in out:
            s = (s + 1) % (2**31)
        out.append(int(s))
    return out


class SuperSuitVecEnv(VecEnv):
    """SB3 ``VecEnv`` with one slot per agent per copy of a PettingZoo ``ParallelEnv`` (parameter sharing).

    Slot ``c * M + j`` is agent ``possible_agents[j]`` of copy ``c``; ``num_envs = n_copies * M``. Every slot gets its
    own observation and its own (here: the team) reward; SuperSuit steps all agents of a copy together and resets
    the copy when all of them are done.

    Differences from SB3's ``DummyVecEnv`` that follow from slots sharing an env:

    * :meth:`seed` seeds *copies*: copy c gets ``seed + c`` at the next reset (the list it returns has one entry per
      slot, equal within a copy). A copy that was never seeded gets a distinct OS-entropy seed at its first reset.
    * :meth:`set_options`: options are per copy; the slots of one copy must carry equal options (else ``ValueError``
      at reset).
    * :meth:`env_method` / :meth:`set_attr` act once per distinct copy among ``indices`` (calling a method M times on
      the same env would repeat its side effects) on the unwrapped PettingZoo env; the result is repeated per slot.
    * :meth:`render` renders copy 0 only (SuperSuit's behaviour).

    Args:
        parallel_env: the PettingZoo env to copy (all agents must share observation and action spaces, and no agent
            may leave before the others: SuperSuit's constraints).
        n_copies: number of concatenated copies (>= 1). Copies are cloned with cloudpickle and stepped in this
            process (SuperSuit's ``num_cpus=0``).
    """

    def __init__(self, parallel_env: ParallelEnv, n_copies: int = 1) -> None:
        if not isinstance(parallel_env, ParallelEnv):
            raise TypeError(f"parallel_env must be a PettingZoo ParallelEnv, got {type(parallel_env).__name__}")
        if isinstance(n_copies, bool) or not isinstance(n_copies, (int, np.integer)) or n_copies < 1:
            raise ValueError(f"n_copies must be an int >= 1, got {n_copies!r}")
        self.n_copies = int(n_copies)
        self.agent_ids: list[str] = list(parallel_env.possible_agents)
        self.n_agents = len(self.agent_ids)
        markov = supersuit.pettingzoo_env_to_vec_env_v1(_NestResetInfos(parallel_env))
        #: SuperSuit's gymnasium-base ``ConcatVecEnv`` (copies in ``venv.vec_envs``).
        self.venv = supersuit.concat_vec_envs_v1(markov, self.n_copies, num_cpus=0, base_class="gymnasium")
        if not hasattr(self.venv, "vec_envs") or len(self.venv.vec_envs) != self.n_copies:
            raise RuntimeError("unexpected SuperSuit layout: ConcatVecEnv.vec_envs should hold one vec env per copy")
        self._copy_seeds: list[int | None] = [None] * self.n_copies
        self._copy_seeded = [False] * self.n_copies
        self._pending_entropy_seeds = _entropy_seeds(self.n_copies)
        super().__init__(self.n_copies * self.n_agents, self.venv.observation_space, self.venv.action_space)

    # ------------------------------------------------------------------ copies and slots
    @property
    def parallel_envs(self) -> list[ParallelEnv]:
        """The unwrapped PettingZoo env of each copy (index c = copy c)."""
        return [vec.par_env.unwrapped for vec in self.venv.vec_envs]

    def _copy_of(self, index: int) -> int:
        if not -self.num_envs <= index < self.num_envs:
            raise IndexError(f"env index {index} out of range for num_envs={self.num_envs}")
        return (index % self.num_envs) // self.n_agents

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    # ------------------------------------------------------------------ seeding and options (defects 1 and 3)
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Store seeds for the next :meth:`reset`: copy c gets ``seed + c``; returns the seed of each slot.

        ``seed=None`` draws a base seed from numpy's global RNG, as SB3's ``VecEnv.seed`` does (so that
        ``stable_baselines3.common.utils.set_random_seed`` makes it reproducible).
        """
        if seed is None:
            # The legacy global RNG on purpose: it is what SB3's set_random_seed seeds (as in VecEnv.seed).
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max - self.n_copies, dtype=np.uint32))  # noqa: NPY002
        self._copy_seeds = [int(seed) + c for c in range(self.n_copies)]
        self._seeds = [self._copy_seeds[i // self.n_agents] for i in range(self.num_envs)]
        return list(self._seeds)

    def _reset_seeds(self) -> None:
        super()._reset_seeds()
        self._copy_seeds = [None] * self.n_copies

    def _copy_options(self, copy: int) -> dict[str, Any] | None:
        slots = self._options[copy * self.n_agents : (copy + 1) * self.n_agents]
        if any(opt != slots[0] for opt in slots[1:]):
            raise ValueError(
                f"the {self.n_agents} slots of copy {copy} share one env and need equal options, got {slots}"
            )
        return dict(slots[0]) if slots[0] else None

    def reset(self) -> VecEnvObs:
        """Reset every copy (forwarding stored seeds and options once) and return the (num_envs, ...) observations.

        Reset infos, one per slot, are in :attr:`reset_infos`.
        """
        observations = []
        self.reset_infos = []
        for c, vec in enumerate(self.venv.vec_envs):
            seed = self._copy_seeds[c]
            if seed is None and not self._copy_seeded[c]:
                # Defect 3: the clones share their RNG state; give each copy its own stream once.
                seed = self._pending_entropy_seeds[c]
            obs, infos = vec.reset(seed=seed, options=self._copy_options(c))
            self._copy_seeded[c] = self._copy_seeded[c] or seed is not None
            observations.append(obs)
            self.reset_infos.extend(info.get(_RESET_INFO_KEY, info) for info in infos)
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(observations, axis=0)

    # ------------------------------------------------------------------ stepping (defects 2 and 4)
    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(np.asarray(actions))

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        terminations = np.asarray(terminations, dtype=bool)
        truncations = np.asarray(truncations, dtype=bool)
        dones = terminations | truncations
        out_infos: list[dict[str, Any]] = []
        for i, info in enumerate(infos):
            info = dict(info)
            reset_info = info.pop(_RESET_INFO_KEY, None)
            if reset_info is not None:  # the copy auto-reset after this step: keep its reset info apart
                self.reset_infos[i] = reset_info
            # Defect 2: a time limit is not a terminal state; SB3's replay buffer bootstraps on this flag.
            info["TimeLimit.truncated"] = bool(truncations[i] and not terminations[i])
            if dones[i] and "terminal_observation" not in info:
                raise RuntimeError(
                    "SuperSuit reported a done slot without terminal_observation: agents of one copy must finish "
                    "together"
                )
            out_infos.append(info)
        return np.asarray(observations), np.asarray(rewards, dtype=np.float32), dones, out_infos

    # ------------------------------------------------------------------ attributes and methods
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``attr_name`` of the PettingZoo env behind each slot (looked up through its wrappers)."""
        wrapped = [vec.par_env.env for vec in self.venv.vec_envs]  # skip our own _NestResetInfos
        return [getattr(wrapped[self._copy_of(i)], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on the unwrapped env of every copy that owns one of ``indices``."""
        envs = self.parallel_envs
        for c in sorted({self._copy_of(i) for i in self._indices(indices)}):
            setattr(envs[c], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call ``method_name`` once per copy among ``indices``; the result of each copy is repeated for its slots."""
        envs = self.parallel_envs
        idx = self._indices(indices)
        results = {
            c: getattr(envs[c], method_name)(*method_args, **method_kwargs)
            for c in sorted({self._copy_of(i) for i in idx})
        }
        return [results[self._copy_of(i)] for i in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Whether a wrapper of the PettingZoo env behind each slot is a ``wrapper_class`` (ours excluded).

        Like SB3's ``is_wrapped``, only wrappers count (objects holding an inner ``.env``), not the env itself.
        SB3 asks this for ``Monitor`` (a Gymnasium wrapper), which a PettingZoo env never has: always False then.
        """
        wrapped = []
        for vec in self.venv.vec_envs:
            env, found = vec.par_env.env, False  # skip our own _NestResetInfos
            while isinstance(getattr(env, "__dict__", None), dict) and "env" in env.__dict__:
                if isinstance(env, wrapper_class):
                    found = True
                    break
                env = env.__dict__["env"]
            wrapped.append(found)
        return [wrapped[self._copy_of(i)] for i in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per copy (not per slot), each from the copy's ``render()``."""
        return [vec.render() for vec in self.venv.vec_envs]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Render copy 0 with the env's own ``render_mode`` (``mode``, if given, must match it)."""
        if mode is not None and mode != self.render_mode:
            warnings.warn(
                f"render(mode={mode!r}) ignored: the PettingZoo env renders in its render_mode={self.render_mode!r}",
                stacklevel=2,
            )
            return None
        return self.venv.render()

    def close(self) -> None:
        self.venv.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_copies={self.n_copies}, n_agents={self.n_agents}, num_envs={self.num_envs})"


def make_shared_policy_env(parallel_env: ParallelEnv, n_copies: int = 1, seed: int | None = None) -> SuperSuitVecEnv:
    """The training env of a shared-policy learner (IDDPG, IPPO, ISAC): ``n_copies`` copies of ``parallel_env``, one
    slot per agent, copy c reset with ``seed + c`` at the first reset (``None``: an OS-entropy seed per copy)."""
    venv = SuperSuitVecEnv(parallel_env, n_copies=n_copies)
    if seed is not None:
        venv.seed(seed)
    return venv


def make_shared_policy_model(
    algo_class: type[BaseAlgorithm],
    venv: SuperSuitVecEnv,
    seed: int | None = None,
    *,
    policy: str | type = "MlpPolicy",
    **kwargs: Any,
) -> BaseAlgorithm:
    """Stock SB3 ``algo_class`` on ``venv`` (:func:`make_shared_policy_env`): one policy shared by every agent slot.

    The networks default to :data:`DEFAULT_NET_ARCH`; ``kwargs`` (``policy_kwargs`` included) override them. IDDPG,
    IPPO and ISAC are this with DDPG (and per-slot noise), PPO and SAC.
    """
    policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
    policy_kwargs.setdefault("net_arch", list(DEFAULT_NET_ARCH))
    return algo_class(policy, venv, seed=seed, policy_kwargs=policy_kwargs, **kwargs)
