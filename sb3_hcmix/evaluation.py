"""One evaluation protocol for every algorithm and reference (docs/MODEL.md §9).

:func:`evaluate_deployment_policy` runs ``n_episodes`` full episodes on a fresh env built from ``config``, episode k
reset with seed ``seed + k``: the joint env and the parallel env draw the same initial AeBS positions and transmit
powers from the same seed (and the UE layout comes from ``config.ue_seed``), so every algorithm, whatever its
interface, is evaluated on the same initial states. It accepts

* an SB3 model (or policy) trained on :class:`env.MultiAeBSJointEnv` (HCMIX/QMIX/VDN-DDPG, stock DDPG/TD3/SAC):
  ``predict`` on the joint observation;
* an IDDPG model (one shared per-agent policy, :mod:`sb3_hcmix.iddpg`): ``predict`` on the stacked (M, obs_dim)
  per-agent observations of :class:`env.MultiAeBSParallelEnv`;
* a plain callable ``fn(observation)`` or ``fn(observation, env)`` returning the joint action, (M, 2) or (2M,)
  (the joint observation and the joint env by default; the stacked agent observations and the parallel env with
  ``interface="per_agent"``).

The interface of a model is detected from its observation space (joint: ``M * 2M + state_dim`` values, per agent:
``2M``). What it returns (:class:`EvaluationResult`): per-episode arrays and mean / 95 % t-interval of

* deployment EE: hover EE (V = 0) of the final positions, ``hover_ee_mbit_per_j`` of the last step, Mbit/J;
* episode EE: mean over the steps of ``ee_mbit_per_j`` (flight power included; what the paper's figures plot);
* capacity (Mbit/s) and energy per 1-s step (J, = P_tot in W: ``*_power_w``) as episode means and at the final step;
* collisions (attempted colliding pairs, summed over the episode), the episode return, the initial layout's EE;
* the initial and final layouts, transmit powers and UE positions of every episode (for maps).

References (§9): :func:`reference_scores` computes, on the UE layout and the transmit powers of each evaluation
episode (same config, same seeds), the mean EE of random layouts, the k-means EE and the optimized-layout EE
(:mod:`env.references`; cached, the optimizer is slow). The transmit powers are drawn per episode, so the
references are computed per episode too and compared episode by episode; :func:`score_deployment` then gives each
episode's deployment EE as a fraction of the optimized EE and the normalised score
(EE - EE_random) / (EE_kmeans - EE_random). Beside the layouts, :func:`reference_scores` flies the energy-aware
heuristic (:func:`energy_aware_policy`: sites assigned by minimum total distance, straight flight at the speed of least
propulsion energy per metre) to the k-means and to the optimized sites through :func:`evaluate_deployment_policy`,
so that the learners' episode EE (flight included) has a reference too.

Models trained behind ``VecNormalize`` are queried on raw observations: wrap them in a callable that normalises.

Statistics: ``mean_confidence_interval`` uses Student's t with n - 1 degrees of freedom. docs/MODEL.md asks for means over
>= 5 training seeds; pool the per-seed means (:func:`mean_confidence_interval` of them) for that level.
:func:`iqm_bootstrap_interval` gives rliable's interquartile mean over seeds with a bootstrap interval.
"""

from __future__ import annotations

import functools
import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
from scipy import stats

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from env import references as refs
from env.physics import evaluate_deployment

Interface = Literal["auto", "joint", "per_agent"]

#: Per-step info keys of the AeBS env logged during training as ``rollout/<key>`` (their episode means).
AEBS_EPISODE_MEAN_INFO_KEYS: tuple[str, ...] = ("capacity_mbps", "power_w", "ee_mbit_per_j")
#: AeBS info keys logged with their value at the episode's last step, as ``rollout/final_<key>`` (the deployment).
AEBS_FINAL_INFO_KEYS: tuple[str, ...] = ("ee_mbit_per_j", "hover_ee_mbit_per_j")


def aebs_info_logger(stats_window_size: int = 100):
    """The training callback of the AeBS experiments: :class:`sb3_hcmix.callbacks.EpisodeInfoLogger` with
    :data:`AEBS_EPISODE_MEAN_INFO_KEYS` and :data:`AEBS_FINAL_INFO_KEYS` (any SB3 algorithm, any AeBS env).

    :param stats_window_size: Number of last episodes averaged in each logged value.
    :return: The callback, e.g. ``model.learn(n, callback=aebs_info_logger())``.
    """
    from sb3_hcmix.callbacks import EpisodeInfoLogger

    return EpisodeInfoLogger(AEBS_EPISODE_MEAN_INFO_KEYS, AEBS_FINAL_INFO_KEYS, stats_window_size=stats_window_size)

#: Per-episode metrics of :class:`EvaluationResult`, in reporting order.
METRIC_NAMES: tuple[str, ...] = (
    "deployment_ee_mbit_per_j",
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


# ============================================================================================== statistics
@dataclass(frozen=True)
class MetricSummary:
    """Mean and two-sided confidence interval (Student's t) of a sample."""

    mean: float
    std: float  #: sample standard deviation (ddof = 1); NaN for n < 2
    half_width: float  #: t_{(1+confidence)/2, n-1} * std / sqrt(n); NaN for n < 2
    low: float
    high: float
    n: int
    confidence: float

    def __str__(self) -> str:
        return f"{self.mean:.4g} ± {self.half_width:.2g} ({self.confidence:.0%} CI, n={self.n})"


def mean_confidence_interval(values: Any, confidence: float = 0.95) -> MetricSummary:
    """Mean of ``values`` and its ``confidence`` interval from the t-distribution with n - 1 degrees of freedom.

    Args:
        values: 1-D sample (any array-like of numbers, n >= 1). NaNs propagate (the result is NaN).
        confidence: in (0, 1), default 0.95.

    Returns:
        :class:`MetricSummary`; with a single value the interval is undefined (NaN half-width).
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = np.asarray(values, dtype=np.float64).ravel()
    n = int(x.size)
    if n == 0:
        raise ValueError("values must hold at least one number")
    mean = float(x.mean())
    if n < 2:
        std = half = math.nan
    else:
        std = float(x.std(ddof=1))
        half = float(stats.t.ppf(0.5 + confidence / 2.0, df=n - 1) * std / math.sqrt(n))
    return MetricSummary(mean, std, half, mean - half, mean + half, n, confidence)



@dataclass(frozen=True)
class IQMSummary:
    """Interquartile mean of a sample and its percentile-bootstrap confidence interval (rliable's protocol, one task)."""

    iqm: float
    low: float
    high: float
    n: int
    confidence: float

    def __str__(self) -> str:
        return f"IQM {self.iqm:.4g} [{self.low:.3g}, {self.high:.3g}] ({self.confidence:.0%} bootstrap CI, n={self.n})"


def iqm_bootstrap_interval(values: Any, confidence: float = 0.95, n_resamples: int = 10_000,
                           seed: int = 0) -> IQMSummary:
    """Interquartile mean (the mean of the middle 50%, ``scipy.stats.trim_mean(x, 0.25)``) and its bootstrap interval.

    Agarwal et al. (2021, rliable) recommend the IQM over seeds: unlike the mean it is not moved by one collapsed or one
    lucky run, and unlike the median it still uses half of the runs. The interval resamples the seeds with replacement
    ``n_resamples`` times (percentile method, a fixed ``seed`` so a table is reproducible). With 5 seeds the IQM is the
    mean of the middle 3 values, and the interval is coarse: read it next to the t-interval of the mean.

    Args:
        values: 1-D sample (n >= 1 numbers, finite).
        confidence: in (0, 1), default 0.95.
        n_resamples: bootstrap resamples (>= 100).
        seed: seed of the resampling.

    Returns:
        :class:`IQMSummary`; with a single value the interval is that value.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 100:
        raise ValueError(f"n_resamples must be an int >= 100, got {n_resamples!r}")
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("values must hold at least one number")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values must be finite, got {x.tolist()!r}")
    x = np.sort(x)  # the interval must not depend on the order the seeds are listed in
    iqm = float(stats.trim_mean(x, 0.25))
    if x.size < 2:
        return IQMSummary(iqm, iqm, iqm, 1, confidence)
    rng = np.random.default_rng(seed)
    resampled = stats.trim_mean(x[rng.integers(0, x.size, size=(n_resamples, x.size))], 0.25, axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(resampled, [alpha, 1.0 - alpha])
    return IQMSummary(iqm, float(low), float(high), int(x.size), confidence)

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
    record.update(
        final_layout=env.aebs_xy.copy(),
        deployment_ee=float(info["hover_ee_mbit_per_j"]),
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


def energy_aware_policy(sites_xy: Any, speed_mps: float | None = None) -> Callable[[np.ndarray, Any], np.ndarray]:
    """A callable policy for the energy-aware heuristic reference (:class:`env.references.EnergyAwareController`).

    At every episode start (env step 0) it assigns the AeBSs to ``sites_xy`` (M, 2) m by minimum total distance
    from the env's initial positions, then flies each straight to its site at ``speed_mps`` (default: the speed of
    least propulsion energy per metre, :func:`env.references.min_energy_speed_mps`) and hovers there. Works with
    both envs (it reads ``env.aebs_xy`` and the step counter); an AeBS still en route at ``max_steps`` ends there.
    """
    state: dict[str, refs.EnergyAwareController] = {}

    def policy(observation: np.ndarray, env: Any) -> np.ndarray:
        controller = state.get("controller")
        if controller is None or controller.config != env.config:
            controller = state["controller"] = refs.EnergyAwareController(sites_xy, env.config, speed_mps)
        if env.sim.t == 0 or controller.targets_xy is None:  # a new episode: assign from its initial layout
            controller.reset(env.aebs_xy)
        return controller.actions(env.aebs_xy)

    return policy


# ============================================================================================== references
@dataclass(frozen=True)
class ReferenceScores:
    """Reference EEs (Mbit/J, hover) on the UE layout and transmit powers of each evaluation episode (§5, §9)."""

    config: AeBSConfig
    seeds: np.ndarray  #: (n,) reset seeds of the evaluation episodes the references belong to
    random_ee_mbit_per_j: np.ndarray  #: (n,) mean EE of ``n_random_layouts`` random layouts
    kmeans_ee_mbit_per_j: np.ndarray  #: (n,)
    optimized_ee_mbit_per_j: np.ndarray  #: (n,) NaN when the optimizer was skipped
    kmeans_layouts: np.ndarray  #: (n, M, 2) m
    optimized_layouts: np.ndarray  #: (n, M, 2) m (NaN when skipped)
    n_random_layouts: int
    optimizer_budget: int | None
    optimizer_time_limit_s: float | None
    optimizer_timed_out: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  #: (n,)
    #: (n,) energy-aware heuristic flying to the k-means sites (:func:`energy_aware_policy`): mean per-step EE of
    #: the episode, flight power included (as ``EvaluationResult.episode_ee_mbit_per_j``) ...
    heuristic_kmeans_episode_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) ... and the hover EE of where it ended (as ``EvaluationResult.deployment_ee_mbit_per_j``)
    heuristic_kmeans_deployment_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) the same heuristic flying to the optimized sites; NaN when the optimizer was skipped
    heuristic_optimized_episode_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heuristic_optimized_deployment_ee_mbit_per_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: (n,) wall time of computing the k-means / optimized layout of each episode (its first computation in this
    #: process: the cache returns it afterwards), s; what a learned policy's ``inference_wall_s`` replaces
    kmeans_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    optimizer_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        return {
            name: mean_confidence_interval(getattr(self, name), confidence)
            for name in ("random_ee_mbit_per_j", "kmeans_ee_mbit_per_j", "optimized_ee_mbit_per_j",
                         "heuristic_kmeans_episode_ee_mbit_per_j", "heuristic_kmeans_deployment_ee_mbit_per_j",
                         "heuristic_optimized_episode_ee_mbit_per_j", "heuristic_optimized_deployment_ee_mbit_per_j")
        }


#: Salt of the references' RNG streams, so they never coincide with the env's stream of the same seed.
_REFERENCE_SALT = 0x5E9_2023


def _episode_state(config: AeBSConfig, episode_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """UE positions and transmit powers of the episode reset with ``episode_seed`` (what the policies face)."""
    env = MultiAeBSParallelEnv(config)
    env.reset(seed=episode_seed)
    return env.ue_xy.copy(), env.tx_power_w.copy()


@functools.lru_cache(maxsize=4096)
def _episode_references(
    config: AeBSConfig,
    episode_seed: int,
    n_random_layouts: int,
    optimizer_budget: int | None,
    optimizer_time_limit_s: float | None,
) -> tuple[float, float, float, np.ndarray, np.ndarray, bool, float, float, float, float, float, float]:
    """(random EE, k-means EE, optimized EE in bit/J, k-means layout, optimized layout, timed out, then the
    heuristic's episode EE and deployment EE in Mbit/J to the k-means sites, then to the optimized sites, then the
    wall time of computing the k-means and the optimized layout in s (NaN when skipped)) of one episode.

    Cached per argument tuple (``AeBSConfig`` is frozen, hence hashable): the optimizer costs seconds per episode.
    The three references draw from independent streams, so changing the optimizer budget leaves the random and
    k-means numbers unchanged. The heuristic is deterministic (no stream): it flies the episode itself, through
    :func:`evaluate_deployment_policy` with the episode's seed, as the learners are scored.
    """
    ue_xy, tx_power_w = _episode_state(config, episode_seed)
    rng_random, rng_kmeans, rng_opt = (
        np.random.default_rng(s) for s in np.random.SeedSequence([_REFERENCE_SALT, episode_seed]).spawn(3)
    )
    random_ee = refs.mean_random_ee(ue_xy, tx_power_w, config, rng_random, n_layouts=n_random_layouts)
    t0 = time.perf_counter()
    kmeans_xy = refs.kmeans_layout(ue_xy, config, rng_kmeans)
    kmeans_s = time.perf_counter() - t0
    kmeans_ee = float(evaluate_deployment(kmeans_xy, ue_xy, tx_power_w, config).energy_efficiency)
    if optimizer_budget is None:
        opt_xy, opt_ee, timed_out, optimizer_s = np.full_like(kmeans_xy, np.nan), math.nan, False, math.nan
    else:
        t0 = time.perf_counter()
        res = refs.optimize_layout(
            ue_xy, tx_power_w, config, rng_opt, budget=optimizer_budget, time_limit_s=optimizer_time_limit_s
        )
        optimizer_s = time.perf_counter() - t0
        opt_xy, opt_ee, timed_out = res.layout, float(res.energy_efficiency), bool(res.timed_out)
    heuristic_kmeans = _heuristic_episode(config, episode_seed, kmeans_xy)
    heuristic_opt = (math.nan, math.nan) if optimizer_budget is None else _heuristic_episode(config, episode_seed, opt_xy)
    for arr in (kmeans_xy, opt_xy):
        arr.setflags(write=False)  # cached: callers must not mutate
    return ((float(random_ee), kmeans_ee, opt_ee, kmeans_xy, opt_xy, timed_out) + heuristic_kmeans + heuristic_opt
            + (kmeans_s, optimizer_s))


def _heuristic_episode(config: AeBSConfig, episode_seed: int, sites_xy: np.ndarray) -> tuple[float, float]:
    """(episode EE, deployment EE) in Mbit/J of :func:`energy_aware_policy` to ``sites_xy`` in one episode."""
    result = evaluate_deployment_policy(energy_aware_policy(sites_xy), config, n_episodes=1, seed=episode_seed)
    return float(result.episode_ee_mbit_per_j[0]), float(result.deployment_ee_mbit_per_j[0])


def reference_scores(
    config: AeBSConfig,
    seed: int = 0,
    n_episodes: int = 10,
    *,
    n_random_layouts: int = 500,
    optimizer_budget: int | None = 8,
    optimizer_time_limit_s: float | None = refs.OPTIMIZER_TIME_LIMIT_S,
) -> ReferenceScores:
    """Random / k-means / optimized reference EEs for the evaluation episodes ``seed .. seed + n_episodes - 1``.

    Each episode's references use that episode's UE layout and transmit powers (drawn at reset), i.e. exactly the
    scenario an algorithm faced in :func:`evaluate_deployment_policy` with the same ``config``, ``seed`` and
    ``n_episodes``. Results are cached per (config, episode seed, settings) for the life of the process.

    Args:
        config: the scenario.
        seed: reset seed of the first evaluation episode.
        n_episodes: number of evaluation episodes.
        n_random_layouts: random layouts averaged for the random reference (docs/MODEL.md §5: 500).
        optimizer_budget: starts of :func:`env.references.optimize_layout` (spec: 8, ~10 s per episode at M = 10);
            ``None`` skips the optimizer (optimized EE = NaN).
        optimizer_time_limit_s: wall-clock safety net of one optimizer run (None: none). The optimizer's budget is
            work (starts), so its result depends only on the seed; a net that binds makes the optimized EE depend
            on machine load, and ``optimizer_timed_out`` says when it did.

    Returns:
        :class:`ReferenceScores` (EE in Mbit/J), with the episode and deployment EE of the energy-aware heuristic
        flying each episode to its k-means and optimized sites (NaN for the optimized ones when skipped).
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    n_episodes, seed = _check_episodes(n_episodes, seed)
    if isinstance(n_random_layouts, bool) or not isinstance(n_random_layouts, (int, np.integer)) or n_random_layouts < 1:
        raise ValueError(f"n_random_layouts must be an int >= 1, got {n_random_layouts!r}")
    if optimizer_budget is not None and (
        isinstance(optimizer_budget, bool) or not isinstance(optimizer_budget, (int, np.integer)) or optimizer_budget < 1
    ):
        raise ValueError(f"optimizer_budget must be an int >= 1 or None, got {optimizer_budget!r}")
    budget = None if optimizer_budget is None else int(optimizer_budget)
    limit = None if optimizer_time_limit_s is None else float(optimizer_time_limit_s)
    rows = [_episode_references(config, s, int(n_random_layouts), budget, limit) for s in range(seed, seed + n_episodes)]
    to_mbit = 1e-6
    return ReferenceScores(
        config=config,
        seeds=np.arange(seed, seed + n_episodes),
        random_ee_mbit_per_j=np.array([r[0] for r in rows]) * to_mbit,
        kmeans_ee_mbit_per_j=np.array([r[1] for r in rows]) * to_mbit,
        optimized_ee_mbit_per_j=np.array([r[2] for r in rows]) * to_mbit,
        kmeans_layouts=np.stack([r[3] for r in rows]),
        optimized_layouts=np.stack([r[4] for r in rows]),
        n_random_layouts=int(n_random_layouts),
        optimizer_budget=budget,
        optimizer_time_limit_s=limit,
        optimizer_timed_out=np.array([r[5] for r in rows], dtype=bool),
        heuristic_kmeans_episode_ee_mbit_per_j=np.array([r[6] for r in rows]),
        heuristic_kmeans_deployment_ee_mbit_per_j=np.array([r[7] for r in rows]),
        heuristic_optimized_episode_ee_mbit_per_j=np.array([r[8] for r in rows]),
        heuristic_optimized_deployment_ee_mbit_per_j=np.array([r[9] for r in rows]),
        kmeans_wall_s=np.array([r[10] for r in rows]),
        optimizer_wall_s=np.array([r[11] for r in rows]),
    )


def clear_reference_cache() -> None:
    """Forget the cached references (e.g. after changing env.references)."""
    _episode_references.cache_clear()


# ============================================================================================== scores
def normalized_score(ee: Any, random_ee: Any, kmeans_ee: Any) -> np.ndarray:
    """(EE - EE_random) / (EE_kmeans - EE_random), elementwise: 0 at random level, 1 at k-means level.

    The one implementation (``score_deployment``, the tables of ``compare`` / ``reproduce`` and ``evaluate`` call
    it); a NaN reference (a missing one) gives NaN, without a warning.
    """
    ee, r, k = (np.asarray(a, dtype=np.float64) for a in (ee, random_ee, kmeans_ee))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (ee - r) / (k - r)


def fraction_of_optimized(ee: Any, optimized_ee: Any) -> np.ndarray:
    """EE / EE_optimized, elementwise (NaN where the optimizer did not run, without a warning)."""
    ee, opt = (np.asarray(a, dtype=np.float64) for a in (ee, optimized_ee))
    with np.errstate(divide="ignore", invalid="ignore"):
        return ee / opt


@dataclass(frozen=True)
class DeploymentScores:
    """An algorithm's deployment EE against the references, episode by episode (same seeds)."""

    seeds: np.ndarray  #: (n,)
    deployment_ee_mbit_per_j: np.ndarray  #: (n,)
    random_ee_mbit_per_j: np.ndarray  #: (n,)
    kmeans_ee_mbit_per_j: np.ndarray  #: (n,)
    optimized_ee_mbit_per_j: np.ndarray  #: (n,)
    fraction_of_optimized: np.ndarray  #: (n,) deployment EE / optimized EE
    normalized_score: np.ndarray  #: (n,) (EE - EE_random) / (EE_kmeans - EE_random)

    def summary(self, confidence: float = 0.95) -> dict[str, MetricSummary]:
        return {
            name: mean_confidence_interval(getattr(self, name), confidence)
            for name in ("deployment_ee_mbit_per_j", "fraction_of_optimized", "normalized_score")
        }


def score_deployment(result: EvaluationResult, references: ReferenceScores) -> DeploymentScores:
    """Pair each evaluation episode with its references: fraction of optimized EE and normalised score.

    Raises:
        ValueError: if ``result`` and ``references`` were not computed for the same config and episode seeds.
    """
    if result.config != references.config:
        raise ValueError("result and references were computed for different configs")
    if not np.array_equal(result.seeds, references.seeds):
        raise ValueError(
            f"result seeds {result.seeds.tolist()} differ from reference seeds {references.seeds.tolist()}: "
            "call reference_scores with the evaluation's seed and n_episodes"
        )
    ee = result.deployment_ee_mbit_per_j
    return DeploymentScores(
        seeds=result.seeds.copy(),
        deployment_ee_mbit_per_j=ee.copy(),
        random_ee_mbit_per_j=references.random_ee_mbit_per_j.copy(),
        kmeans_ee_mbit_per_j=references.kmeans_ee_mbit_per_j.copy(),
        optimized_ee_mbit_per_j=references.optimized_ee_mbit_per_j.copy(),
        fraction_of_optimized=fraction_of_optimized(ee, references.optimized_ee_mbit_per_j),
        normalized_score=normalized_score(ee, references.random_ee_mbit_per_j, references.kmeans_ee_mbit_per_j),
    )



# ============================================================================================== held-out layouts
#: Reset seed of the first held-out evaluation episode. Training envs are seeded with the run's seed (+ the copy
#: index) and the regular evaluation starts at 100000; the held-out episodes start far above both, so their UE
#: layouts come from seeds no training run or regular evaluation uses.
HELD_OUT_SEED = 9_000_000
#: The UE distributions of the held-out set (:data:`env.config.UE_DISTRIBUTIONS`).
HELD_OUT_DISTRIBUTIONS: tuple[str, ...] = ("uniform", "hotspots")


def held_out_config(config: AeBSConfig, distribution: str) -> AeBSConfig:
    """The config of the held-out episodes of ``distribution``: ``config`` with a fresh UE layout of that
    distribution per episode (``resample_ues=True``; the hotspot fields are ``config``'s).

    Raises:
        ValueError: on an unknown distribution, or when a model trained on ``config`` could not be run on it (its
            global state would lack the UE histogram: obs_mode="paper" without ``resample_ues``).
    """
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    if distribution not in HELD_OUT_DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {list(HELD_OUT_DISTRIBUTIONS)}, got {distribution!r}")
    held = config.replace(resample_ues=True, ue_distribution=distribution)
    if held.state_dim != config.state_dim:
        raise ValueError(
            "held-out layouts need a model whose global state carries the UE histogram (obs_mode='local', or "
            f"resample_ues=True in training); this config has obs_mode={config.obs_mode!r} and resample_ues=False"
        )
    return held


@dataclass(frozen=True)
class HeldOutEvaluation:
    """One policy on the held-out layouts of one distribution, with the references on the same layouts."""

    distribution: str
    result: EvaluationResult
    references: ReferenceScores
    scores: DeploymentScores


def evaluate_held_out(
    policy: Any,
    config: AeBSConfig,
    n_episodes: int = 10,
    seed: int = HELD_OUT_SEED,
    *,
    distributions: tuple[str, ...] = HELD_OUT_DISTRIBUTIONS,
    deterministic: bool = True,
    n_random_layouts: int = 500,
    optimizer_budget: int | None = 8,
    optimizer_time_limit_s: float | None = refs.OPTIMIZER_TIME_LIMIT_S,
) -> dict[str, HeldOutEvaluation]:
    """Score ``policy`` (trained on ``config``) on UE layouts it never saw: for each distribution, ``n_episodes``
    episodes of :func:`held_out_config`, reset with seeds ``seed ..`` (each a fresh layout), scored against the
    random / k-means / optimized layouts of the same episodes (:func:`reference_scores`, :func:`score_deployment`).

    :return: ``{distribution: HeldOutEvaluation}``.
    """
    out = {}
    for distribution in distributions:
        held = held_out_config(config, distribution)
        result = evaluate_deployment_policy(policy, held, n_episodes=n_episodes, seed=seed,
                                            deterministic=deterministic)
        references = reference_scores(held, seed=seed, n_episodes=n_episodes, n_random_layouts=n_random_layouts,
                                      optimizer_budget=optimizer_budget, optimizer_time_limit_s=optimizer_time_limit_s)
        out[distribution] = HeldOutEvaluation(distribution, result, references, score_deployment(result, references))
    return out
