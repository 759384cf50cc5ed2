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

Modules, one job each (everything is importable from here): :mod:`~env.evaluation.statistics` (intervals),
:mod:`~env.evaluation.episodes` (the episodes and the scripted policies),
:mod:`~env.evaluation.references` (the references and the scores against them),
:mod:`~env.evaluation.held_out` (held-out UE layouts).
"""


from env.evaluation.episodes import (
    AEBS_EPISODE_MEAN_INFO_KEYS,
    AEBS_FINAL_INFO_KEYS,
    DEMONSTRATION_SITES,
    METRIC_NAMES,
    EvaluationResult,
    Interface,
    detect_interface,
    energy_aware_policy,
    energy_aware_vec_policy,
    evaluate_deployment_policy,
    fly_to_layout_policy,
    hover_policy,
)
from env.evaluation.held_out import (
    HELD_OUT_DISTRIBUTIONS,
    HELD_OUT_SEED,
    HeldOutEvaluation,
    evaluate_held_out,
    held_out_config,
)
from env.evaluation.references import (
    DeploymentScores,
    ReferenceScores,
    _episode_references,
    _episode_state,
    clear_reference_cache,
    fraction_of_optimized,
    normalized_score,
    reference_scores,
    score_deployment,
)
from env.evaluation.statistics import IQMSummary, MetricSummary, iqm_bootstrap_interval, mean_confidence_interval

__all__ = [
    "AEBS_EPISODE_MEAN_INFO_KEYS",
    "AEBS_FINAL_INFO_KEYS",
    "HELD_OUT_DISTRIBUTIONS",
    "HELD_OUT_SEED",
    "METRIC_NAMES",
    "DeploymentScores",
    "EvaluationResult",
    "HeldOutEvaluation",
    "IQMSummary",
    "Interface",
    "MetricSummary",
    "ReferenceScores",
    "_episode_references",
    "_episode_state",
    "clear_reference_cache",
    "detect_interface",
    "energy_aware_policy",
    "energy_aware_vec_policy",
    "DEMONSTRATION_SITES",
    "evaluate_deployment_policy",
    "evaluate_held_out",
    "fly_to_layout_policy",
    "fraction_of_optimized",
    "held_out_config",
    "hover_policy",
    "iqm_bootstrap_interval",
    "mean_confidence_interval",
    "normalized_score",
    "reference_scores",
    "score_deployment",
]
