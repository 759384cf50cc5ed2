"""The evaluation episodes (docs/MODEL.md §9): any policy, model or callable, on the same reset seeds; the scripted
policies (hover, fly to a layout, the energy-aware heuristic). See :mod:`env.evaluation`.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv, qos
from env import references as refs
from env.evaluation.statistics import MetricSummary, mean_confidence_interval

Interface = Literal["auto", "joint", "per_agent"]

#: Per-step info keys of the AeBS env logged during training as ``rollout/<key>`` (their episode means).
AEBS_EPISODE_MEAN_INFO_KEYS: tuple[str, ...] = ("capacity_mbps", "power_w", "ee_mbit_per_j")
#: AeBS info keys logged with their value at the episode's last step, as ``rollout/final_<key>`` (the deployment).
AEBS_FINAL_INFO_KEYS: tuple[str, ...] = ("ee_mbit_per_j", "hover_ee_mbit_per_j", "coverage", "jain_index",
                                         "p5_rate_mbps")


#: Per-episode metrics of :class:`EvaluationResult`, in reporting order.
METRIC_NAMES: tuple[str, ...] = (
    "deployment_ee_mbit_per_j",
    "deployment_objective_mbit_per_j",
    "deployment_coverage",
    "deployment_jain_index",
    "deployment_median_rate_mbps",
    "deployment_p5_rate_mbps",
    "episode_ee_mbit_per_j",
    "final_ee_mbit_per_j",
    "initial_ee_mbit_per_j",
    "episode_capacity_mbps",
    "final_capacity_mbps",
    "episode_power_w",
    "final_power_w",
    "total_energy_j",
    "collisions",
    "episode_return",
)



# ============================================================================================== episodes
@dataclass(frozen=True)
class EvaluationResult:
    """Outcome of :func:`evaluate_deployment_policy`: one entry per evaluation episode (seeds ``seeds``).

    EE in Mbit/J, capacity in Mbit/s, power in W (= the paper's "energy consumption" in J per 1-s step, docs/MODEL.md
    §1.12; ``total_energy_j`` is the episode's energy with the env's dt), positions in m. ``final_*`` values are
    those of the last step; ``episode_*`` values are means over the episode's steps.
    """

    config: AeBSConfig
    interface: str  #: "joint" or "per_agent": how the policy was queried
    deterministic: bool
    seeds: np.ndarray  #: (n,) env reset seed of each episode
    deployment_ee_mbit_per_j: np.ndarray  #: (n,) hover EE of the final layout (V = 0)
    #: (n,) the configured objective of the final layout, hovering (env.qos.objective_value; = the EE under "ee")
    deployment_objective_mbit_per_j: np.ndarray
    deployment_coverage: np.ndarray  #: (n,) fraction of UEs at or above config.min_rate_bps, final layout
    deployment_jain_index: np.ndarray  #: (n,) Jain's index of the final layout's UE rates
    deployment_median_rate_mbps: np.ndarray  #: (n,) median UE rate of the final layout
    deployment_p5_rate_mbps: np.ndarray  #: (n,) 5th-percentile UE rate of the final layout
    episode_ee_mbit_per_j: np.ndarray  #: (n,) mean per-step EE, flight power included
    final_ee_mbit_per_j: np.ndarray  #: (n,) per-step EE of the last step, flight power included
    initial_ee_mbit_per_j: np.ndarray  #: (n,) hover EE of the initial (reset) layout
    episode_capacity_mbps: np.ndarray  #: (n,)
    final_capacity_mbps: np.ndarray  #: (n,)
    episode_power_w: np.ndarray  #: (n,) mean P_tot over the steps = the paper's "energy" in J per 1-s step
    final_power_w: np.ndarray  #: (n,) P_tot of the last step
    total_energy_j: np.ndarray  #: (n,) sum of the steps' energy_j
    collisions: np.ndarray  #: (n,) int, attempted colliding pairs summed over the episode
    episode_return: np.ndarray  #: (n,) sum of the team rewards
    episode_length: np.ndarray  #: (n,) int, steps
    initial_layouts: np.ndarray  #: (n, M, 2) m
    final_layouts: np.ndarray  #: (n, M, 2) m
    tx_power_w: np.ndarray  #: (n, M) W
    ue_xy: np.ndarray  #: (n, U, 2) m (identical rows unless config.resample_ues)
    #: (n,) wall time of the policy's decisions over the episode (``predict`` or the callable, not the env), s:
    #: the cost of deploying it on a layout, to set against computing the k-means or optimized layout
    inference_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_episodes(self) -> int:
        return int(self.seeds.size)

    def metrics(self) -> dict[str, np.ndarray]:
        """The per-episode arrays of :data:`METRIC_NAMES`."""
        return {name: getattr(self, name) for name in METRIC_NAMES}

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        """Mean and t-interval of every metric of :data:`METRIC_NAMES`."""
        return {name: mean_confidence_interval(v, confidence) for name, v in self.metrics().items()}

    def mean(self, name: str) -> float:
        """Mean over episodes of one metric."""
        if name not in METRIC_NAMES:
            raise KeyError(f"unknown metric {name!r}; known: {list(METRIC_NAMES)}")
        return float(np.mean(getattr(self, name)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: config, per-episode lists and summaries (mean, half_width, low, high)."""
        out: dict[str, Any] = {"config": self.config.to_dict(), "interface": self.interface,
                               "deterministic": self.deterministic}
        for f in fields(self):
            if f.name in ("config", "interface", "deterministic"):
                continue
            out[f.name] = np.asarray(getattr(self, f.name)).tolist()
        out["summary"] = {k: {"mean": s.mean, "half_width": s.half_width, "low": s.low, "high": s.high, "n": s.n}
                          for k, s in self.summary().items()}
        return out


def _has_predict(obj: Any) -> bool:
    return callable(getattr(obj, "predict", None)) and hasattr(obj, "observation_space")


def detect_interface(policy: Any, config: AeBSConfig) -> str:
    """The interface ("joint" or "per_agent") of an SB3 model/policy, from the size of its observation space.

    Raises:
        ValueError: if the observation space fits neither env of ``config``.
    """
    shape = tuple(getattr(policy.observation_space, "shape", ()) or ())
    joint_dim = config.n_aebs * config.agent_obs_dim + config.state_dim
    if shape == (joint_dim,):
        return "joint"
    if shape == (config.agent_obs_dim,):
        return "per_agent"
    raise ValueError(
        f"the model's observation space {shape} fits neither the joint env ({joint_dim},) nor one agent "
        f"({config.agent_obs_dim},) of config n_aebs={config.n_aebs}: was it trained on another config?"
    )


def _n_positional(fn: Callable) -> int | None:
    """How many positional arguments ``fn`` accepts (None: unlimited or unknown)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    n = 0
    for p in sig.parameters.values():
        if p.kind is inspect.Parameter.VAR_POSITIONAL:
            return None
        if p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD):
            n += 1
    return n


def _make_actor(policy: Any, deterministic: bool) -> Callable[[np.ndarray, Any], np.ndarray]:
    """A uniform ``act(observation, env) -> actions`` for models and callables."""
    if _has_predict(policy):
        def act(obs: np.ndarray, env: Any) -> np.ndarray:
            action, _ = policy.predict(obs, deterministic=deterministic)
            return np.asarray(action)

        return act
    if not callable(policy):
        raise TypeError(f"policy must be an SB3 model/policy (with .predict) or a callable, got {type(policy).__name__}")
    n_args = _n_positional(policy)
    if n_args == 1:
        return lambda obs, env: np.asarray(policy(obs))
    return lambda obs, env: np.asarray(policy(obs, env))


def _check_episodes(n_episodes: object, seed: object) -> tuple[int, int]:
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"n_episodes must be an int >= 1, got {n_episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    return int(n_episodes), int(seed)


def _run_episode(env: Any, per_agent: bool, act: Callable, episode_seed: int) -> dict[str, Any]:
    """One full episode; returns the raw per-episode record."""
    cfg: AeBSConfig = env.config
    obs, info = env.reset(seed=episode_seed)
    if per_agent:
        agents = list(env.possible_agents)
        info = info[agents[0]]
    record: dict[str, Any] = {
        "initial_layout": env.aebs_xy.copy(),
        "tx_power_w": env.tx_power_w.copy(),
        "ue_xy": env.ue_xy.copy(),
        "initial_ee": float(info["hover_ee_mbit_per_j"]),
    }
    ee, cap, power, energy_j, collisions, ret = [], [], [], [], 0, 0.0
    inference_s = 0.0
    done = False
    while not done:
        if per_agent:
            stacked = np.stack([obs[a] for a in agents])
            t0 = time.perf_counter()
            action = act(stacked, env).reshape(cfg.n_aebs, 2)
            inference_s += time.perf_counter() - t0
            obs, rewards, terms, truncs, infos = env.step({a: action[i] for i, a in enumerate(agents)})
            reward, info = float(rewards[agents[0]]), infos[agents[0]]
            done = all(terms.values()) or all(truncs.values())
        else:
            t0 = time.perf_counter()
            action = act(obs, env)
            inference_s += time.perf_counter() - t0
            obs, reward, term, trunc, info = env.step(action)
            done = bool(term or trunc)
        ee.append(info["ee_mbit_per_j"])
        cap.append(info["capacity_mbps"])
        power.append(info["power_w"])
        energy_j.append(info["energy_j"])
        collisions += int(info["collisions"])
        ret += float(reward)
    # the rates do not depend on the speed: the last step's are the final layout's
    shortfall = float(info["rate_shortfall"])
    record.update(
        final_layout=env.aebs_xy.copy(),
        deployment_ee=float(info["hover_ee_mbit_per_j"]),
        deployment_objective=float(qos.objective_value(float(info["hover_ee_mbit_per_j"]), shortfall, cfg,
                                                       ee_per_mbit_per_j=1.0)),
        **{f"deployment_{k}": float(info[k]) for k in qos.PER_USER_METRICS},
        episode_ee=float(np.mean(ee)),
        final_ee=float(ee[-1]),
        episode_capacity=float(np.mean(cap)),
        final_capacity=float(cap[-1]),
        episode_power=float(np.mean(power)),
        final_power=float(power[-1]),
        total_energy=float(np.sum(energy_j)),
        collisions=collisions,
        episode_return=ret,
        length=len(ee),
        inference_s=inference_s,
    )
    return record


def evaluate_deployment_policy(
    policy: Any,
    config: AeBSConfig,
    n_episodes: int = 10,
    seed: int = 0,
    deterministic: bool = True,
    interface: Interface = "auto",
) -> EvaluationResult:
    """Run ``n_episodes`` full episodes of ``policy`` and report deployment quality (docs/MODEL.md §9).

    Episode k runs on a fresh env built from ``config`` and reset with seed ``seed + k``, so every algorithm (and
    every interface) starts from the same initial positions and transmit powers.

    Args:
        policy: an SB3 model or policy with ``predict`` (trained on :class:`env.MultiAeBSJointEnv`, or an IDDPG
            model on per-agent observations), or a callable ``fn(obs)`` / ``fn(obs, env)`` returning the joint
            action ((M, 2) or (2M,)).
        config: the scenario to evaluate on (must be the one the model was trained for).
        n_episodes: number of episodes (>= 1; docs/MODEL.md asks for >= 10).
        seed: reset seed of the first episode (>= 0).
        deterministic: passed to ``predict`` (ignored for callables).
        interface: "auto" (models: from the observation space; callables: "joint"), "joint" (joint observation,
            :class:`env.MultiAeBSJointEnv`) or "per_agent" (stacked (M, obs_dim) agent observations,
            :class:`env.MultiAeBSParallelEnv`).

    Returns:
        :class:`EvaluationResult`.
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    n_episodes, seed = _check_episodes(n_episodes, seed)
    if interface not in ("auto", "joint", "per_agent"):
        raise ValueError(f"interface must be 'auto', 'joint' or 'per_agent', got {interface!r}")
    if interface == "auto":
        interface = detect_interface(policy, config) if _has_predict(policy) else "joint"
    elif _has_predict(policy):
        detected = detect_interface(policy, config)
        if detected != interface:
            raise ValueError(f"interface={interface!r} but the model's observation space is the {detected!r} one")
    per_agent = interface == "per_agent"
    act = _make_actor(policy, deterministic)
    env = MultiAeBSParallelEnv(config) if per_agent else MultiAeBSJointEnv(config)
    try:
        records = [_run_episode(env, per_agent, act, seed + k) for k in range(n_episodes)]
    finally:
        env.close()

    def col(key: str, dtype: Any = np.float64) -> np.ndarray:
        return np.asarray([r[key] for r in records], dtype=dtype)

    return EvaluationResult(
        config=config,
        interface=interface,
        deterministic=bool(deterministic),
        seeds=np.arange(seed, seed + n_episodes),
        deployment_ee_mbit_per_j=col("deployment_ee"),
        deployment_objective_mbit_per_j=col("deployment_objective"),
        **{f"deployment_{k}": col(f"deployment_{k}") for k in qos.PER_USER_METRICS},
        episode_ee_mbit_per_j=col("episode_ee"),
        final_ee_mbit_per_j=col("final_ee"),
        initial_ee_mbit_per_j=col("initial_ee"),
        episode_capacity_mbps=col("episode_capacity"),
        final_capacity_mbps=col("final_capacity"),
        episode_power_w=col("episode_power"),
        final_power_w=col("final_power"),
        total_energy_j=col("total_energy"),
        collisions=col("collisions", np.int64),
        episode_return=col("episode_return"),
        episode_length=col("length", np.int64),
        initial_layouts=np.stack([r["initial_layout"] for r in records]),
        final_layouts=np.stack([r["final_layout"] for r in records]),
        tx_power_w=np.stack([r["tx_power_w"] for r in records]),
        ue_xy=np.stack([r["ue_xy"] for r in records]),
        inference_wall_s=col("inference_s"),
    )


# ---------------------------------------------------------------------------------------------- simple policies
def hover_policy(observation: np.ndarray, env: Any) -> np.ndarray:
    """All-zero joint action: every AeBS stays where it was placed (deployment EE = initial layout's EE)."""
    return np.zeros((env.config.n_aebs, 2))


def fly_to_layout_policy(target_xy: Any) -> Callable[[np.ndarray, Any], np.ndarray]:
    """A callable policy that flies every AeBS straight to ``target_xy`` (M, 2) m at up to ``max_step_m`` per axis.

    Useful to score a reference layout through the same protocol as the learners (collisions can delay arrival).
    """
    target = np.asarray(target_xy, dtype=np.float64)

    def policy(observation: np.ndarray, env: Any) -> np.ndarray:
        if target.shape != env.aebs_xy.shape:
            raise ValueError(f"target_xy must have shape {env.aebs_xy.shape}, got {target.shape}")
        return np.clip((target - env.aebs_xy) / env.config.max_step_m, -1.0, 1.0)

    return policy


#: Site choices of :func:`energy_aware_vec_policy`: the reference layouts a demonstration can fly to.
DEMONSTRATION_SITES: tuple[str, ...] = ("kmeans_snapped", "kmeans")


def _check_move_actions(config: AeBSConfig) -> None:
    """The heuristic's actions are moves: an env that reads actions as residuals (``hint_residual_m``) would
    misread them."""
    if config.hint_residual_m > 0.0:
        raise ValueError(f"the energy-aware heuristic acts with moves, and this env has hint_residual_m="
                         f"{config.hint_residual_m!r} (its actions are residuals around the hinted move); fly it in "
                         "the same config with hint_residual_m=0")


def energy_aware_vec_policy(venv: Any, sites: str = "kmeans_snapped", seed: int = 0,
                            speed_mps: float | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """The energy-aware heuristic for every copy of a vectorized AeBS env, as ``policy(obs) -> actions``.

    The policy callable of :func:`sb3_hcmix.demonstrations.fill_replay_buffer` (the demonstrations of
    docs/ALGORITHMS.md): at each episode start it computes the ``sites`` of every copy's UE layout (k-means snapped,
    or k-means; with the env's ``site_hint`` on the same sites, the sites the hint shows each agent) and an
    :class:`env.references.EnergyAwareController` flies the copy's AeBSs there. The copies'
    positions and UEs are read with ``venv.get_attr`` (an :class:`env.AeBSVecEnv`, or a ``DummyVecEnv`` of
    :class:`env.MultiAeBSJointEnv`, under any VecEnv wrapper). Episodes end by the time limit only, so the policy
    counts steps: make a fresh one for each rollout that starts from a reset.

    Args:
        venv: the vectorized env the policy acts in.
        sites: one of :data:`DEMONSTRATION_SITES`.
        seed: seed of the k-means initialisations.
        speed_mps: cruise speed (None: the speed of least propulsion energy per metre).

    Raises:
        ValueError: an unknown ``sites``, or a ``venv`` that is not an AeBS env.
    """
    if sites not in DEMONSTRATION_SITES:
        raise ValueError(f"sites must be one of {list(DEMONSTRATION_SITES)}, got {sites!r}")
    try:
        config = venv.get_attr("config")[0]
    except AttributeError:
        config = None
    if not isinstance(config, AeBSConfig):
        raise ValueError(f"venv must be a vectorized AeBS env (its copies have an AeBSConfig), got {type(venv).__name__}")
    _check_move_actions(config)
    layout = refs.kmeans_snapped_layout if sites == "kmeans_snapped" else refs.kmeans_layout
    # with the env's site hint on these sites, fly to the sites it shows each agent (one k-means, not two that may
    # settle in different optima): the teacher is then a function of what the actors observe
    hinted = config.site_hint == sites
    rng = np.random.default_rng(seed)
    n_envs = venv.num_envs
    controllers: list[refs.EnergyAwareController | None] = [None] * n_envs
    state = {"t": 0}

    def policy(observation: np.ndarray) -> np.ndarray:
        aebs_xy = venv.get_attr("aebs_xy")
        if state["t"] % config.max_steps == 0:  # every copy starts an episode: new sites from its UEs
            site_xys = venv.get_attr("site_xy") if hinted else [None] * n_envs
            for c, (ue_xy, site_xy) in enumerate(zip(venv.get_attr("ue_xy"), site_xys, strict=True)):
                sites_xy = site_xy if hinted else layout(ue_xy, config, rng)
                controllers[c] = refs.EnergyAwareController(sites_xy, config, speed_mps)
                controllers[c].reset(aebs_xy[c])
        state["t"] += 1
        return np.stack([controllers[c].actions(aebs_xy[c]).ravel() for c in range(n_envs)])

    return policy


def energy_aware_policy(sites_xy: Any, speed_mps: float | None = None) -> Callable[[np.ndarray, Any], np.ndarray]:
    """A callable policy for the energy-aware heuristic reference (:class:`env.references.EnergyAwareController`).

    At every episode start (env step 0) it assigns the AeBSs to ``sites_xy`` (M, 2) m by minimum total distance
    from the env's initial positions, then flies each straight to its site at ``speed_mps`` (default: the speed of
    least propulsion energy per metre, :func:`env.references.min_energy_speed_mps`) and hovers there. Works with
    both envs (it reads ``env.aebs_xy`` and the step counter); an AeBS still en route at ``max_steps`` ends there.
    """
    state: dict[str, refs.EnergyAwareController] = {}

    def policy(observation: np.ndarray, env: Any) -> np.ndarray:
        _check_move_actions(env.config)
        controller = state.get("controller")
        if controller is None or controller.config != env.config:
            controller = state["controller"] = refs.EnergyAwareController(sites_xy, env.config, speed_mps)
        if env.sim.t == 0 or controller.targets_xy is None:  # a new episode: assign from its initial layout
            controller.reset(env.aebs_xy)
        return controller.actions(env.aebs_xy)

    return policy
