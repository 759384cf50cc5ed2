"""The shared evaluation protocol (docs/MODEL.md §9): episodes, statistics, references and scores."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from stable_baselines3 import DDPG

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from env.evaluation import (
    METRIC_NAMES,
    EvaluationResult,
    _episode_references,
    detect_interface,
    energy_aware_policy,
    evaluate_deployment_policy,
    fly_to_layout_policy,
    hover_policy,
    iqm_bootstrap_interval,
    mean_confidence_interval,
    normalized_score,
    reference_scores,
    score_deployment,
)
from env.physics import evaluate_deployment
from env.references import assign_sites, min_energy_speed_mps
from sb3_hcmix.iddpg import make_iddpg

# Small networks on 2 cores: one torch thread is ~10x faster than the default (ALGORITHMS.md).
torch.set_num_threads(1)

CFG = AeBSConfig(n_aebs=3, n_ues=20, max_steps=10)
#: A small area, so that 10 steps of at most 100 m per axis reach any point (fly-to-layout tests).
SMALL_AREA = CFG.replace(area_m=500.0)
#: Cheap reference settings for tests (the spec's are 500 random layouts and 8 optimizer starts).
CHEAP_REFS = {"n_random_layouts": 50, "optimizer_starts": 1, "optimizer_time_limit_s": None}


def hover_ee_mbit_per_j(xy: np.ndarray, ue_xy: np.ndarray, tx_power_w: np.ndarray, config: AeBSConfig) -> float:
    return float(evaluate_deployment(xy, ue_xy, tx_power_w, config).energy_efficiency) * 1e-6


# ============================================================================================== statistics
def test_confidence_interval_on_known_numbers():
    s = mean_confidence_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    t_975_4 = 2.7764451051977987  # Student's t quantile, 4 degrees of freedom
    assert s.n == 5 and s.mean == pytest.approx(3.0)
    assert s.std == pytest.approx(math.sqrt(2.5))
    assert s.half_width == pytest.approx(t_975_4 * math.sqrt(2.5) / math.sqrt(5.0))
    assert (s.low, s.high) == pytest.approx((3.0 - s.half_width, 3.0 + s.half_width))
    s90 = mean_confidence_interval([2.0, 4.0], confidence=0.9)
    assert s90.half_width == pytest.approx(6.313751514675043 * math.sqrt(2.0) / math.sqrt(2.0))
    one = mean_confidence_interval([7.0])
    assert one.mean == 7.0 and math.isnan(one.half_width)
    assert mean_confidence_interval([3.0] * 4).half_width == 0.0
    with pytest.raises(ValueError):
        mean_confidence_interval([])
    with pytest.raises(ValueError):
        mean_confidence_interval([1.0, 2.0], confidence=1.0)



def test_iqm_is_the_mean_of_the_middle_half_and_ignores_one_collapsed_seed():
    # 8 values: trim_mean(0.25) drops the 2 lowest and the 2 highest and averages the middle 4
    s = iqm_bootstrap_interval([-50.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0])
    assert s.iqm == pytest.approx((2.0 + 3.0 + 4.0 + 5.0) / 4) and s.n == 8
    five = iqm_bootstrap_interval([0.9, 1.0, 1.1, 1.2, -3.0])  # one collapsed seed of five
    assert five.iqm == pytest.approx((0.9 + 1.0 + 1.1) / 3)
    assert mean_confidence_interval([0.9, 1.0, 1.1, 1.2, -3.0]).mean < 0.3 < five.iqm
    assert five.low <= five.iqm <= five.high and five.low >= -3.0 and five.high <= 1.2
    assert iqm_bootstrap_interval([1.2, -3.0, 1.1, 0.9, 1.0]) == five  # seeded, and the order does not matter
    narrow = iqm_bootstrap_interval([0.9, 1.0, 1.1, 1.2, -3.0], confidence=0.5)
    assert five.low <= narrow.low <= narrow.high <= five.high
    assert iqm_bootstrap_interval([2.5]) == type(five)(2.5, 2.5, 2.5, 1, 0.95)
    for bad, match in (([], "at least one"), ([1.0, float("nan")], "finite")):
        with pytest.raises(ValueError, match=match):
            iqm_bootstrap_interval(bad)
    with pytest.raises(ValueError, match="confidence"):
        iqm_bootstrap_interval([1.0, 2.0], confidence=0.0)
    with pytest.raises(ValueError, match="n_resamples"):
        iqm_bootstrap_interval([1.0, 2.0], n_resamples=10)

# ============================================================================================== episodes
def test_hover_policy_deployment_ee_is_initial_layout_ee():
    result = evaluate_deployment_policy(hover_policy, CFG, n_episodes=3, seed=11)
    assert result.n_episodes == 3 and result.interface == "joint"
    np.testing.assert_array_equal(result.seeds, [11, 12, 13])
    np.testing.assert_array_equal(result.final_layouts, result.initial_layouts)
    for k in range(3):
        expected = hover_ee_mbit_per_j(result.initial_layouts[k], result.ue_xy[k], result.tx_power_w[k], CFG)
        assert result.deployment_ee_mbit_per_j[k] == pytest.approx(expected, rel=1e-12)
    # Hovering has no flight power: every EE flavour coincides, nothing collides.
    np.testing.assert_allclose(result.episode_ee_mbit_per_j, result.deployment_ee_mbit_per_j, rtol=1e-12)
    np.testing.assert_allclose(result.initial_ee_mbit_per_j, result.deployment_ee_mbit_per_j, rtol=1e-12)
    np.testing.assert_array_equal(result.collisions, 0)
    np.testing.assert_array_equal(result.episode_length, CFG.max_steps)
    np.testing.assert_allclose(result.total_energy_j, CFG.max_steps * result.episode_power_w * CFG.dt_s)
    np.testing.assert_allclose(result.episode_return, CFG.max_steps * result.episode_ee_mbit_per_j)
    # The initial states are those of a plain env reset with the same seeds.
    env = MultiAeBSParallelEnv(CFG)
    env.reset(seed=12)
    np.testing.assert_array_equal(result.initial_layouts[1], env.aebs_xy)
    np.testing.assert_array_equal(result.tx_power_w[1], env.tx_power_w)
    summary = result.summary()
    assert set(summary) == set(METRIC_NAMES)
    assert summary["deployment_ee_mbit_per_j"].mean == pytest.approx(result.mean("deployment_ee_mbit_per_j"))
    json.dumps(result.to_dict())


def test_flight_is_reported_both_ways():
    """Flying at full speed: episode EE (flight power) below the deployment EE (hover at the final positions)."""
    result = evaluate_deployment_policy(lambda obs: np.ones(2 * CFG.n_aebs), CFG, n_episodes=2)
    assert np.all(result.episode_ee_mbit_per_j < result.deployment_ee_mbit_per_j)
    assert np.all(result.final_power_w > CFG.n_aebs * 122.0)  # hover alone is 122.8 W per AeBS
    for k in range(2):
        expected = hover_ee_mbit_per_j(result.final_layouts[k], result.ue_xy[k], result.tx_power_w[k], CFG)
        assert result.deployment_ee_mbit_per_j[k] == pytest.approx(expected, rel=1e-12)
    assert not np.array_equal(result.final_layouts, result.initial_layouts)


def test_callables_with_one_or_two_arguments_and_per_agent_interface():
    one = evaluate_deployment_policy(lambda obs: np.zeros(2 * CFG.n_aebs), CFG, n_episodes=2)
    two = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2)
    per_agent = evaluate_deployment_policy(
        lambda obs, env: np.zeros_like(obs[:, :2]), CFG, n_episodes=2, interface="per_agent"
    )
    assert per_agent.interface == "per_agent"
    for r in (two, per_agent):
        np.testing.assert_array_equal(r.deployment_ee_mbit_per_j, one.deployment_ee_mbit_per_j)
        np.testing.assert_array_equal(r.initial_layouts, one.initial_layouts)


def test_stock_ddpg_model_on_joint_env():
    model = DDPG("MlpPolicy", MultiAeBSJointEnv(CFG), seed=0, buffer_size=100)
    assert detect_interface(model, CFG) == "joint"
    result = evaluate_deployment_policy(model, CFG, n_episodes=2, seed=3)
    assert result.interface == "joint"
    hover = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2, seed=3)
    np.testing.assert_array_equal(result.initial_layouts, hover.initial_layouts)  # same initial states
    # The episode is the model's: replay its first deterministic action by hand.
    env = MultiAeBSJointEnv(CFG)
    obs, _ = env.reset(seed=3)
    env.step(model.predict(obs, deterministic=True)[0])
    first = evaluate_deployment_policy(model, CFG.replace(max_steps=1), n_episodes=1, seed=3)
    np.testing.assert_array_equal(first.final_layouts[0], env.aebs_xy)


def test_iddpg_model_on_per_agent_observations():
    model = make_iddpg(MultiAeBSParallelEnv(CFG), seed=0, buffer_size=100)
    assert detect_interface(model, CFG) == "per_agent"
    result = evaluate_deployment_policy(model, CFG, n_episodes=2, seed=3)
    assert result.interface == "per_agent"
    hover = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2, seed=3)
    np.testing.assert_array_equal(result.initial_layouts, hover.initial_layouts)
    env = MultiAeBSParallelEnv(CFG)
    obs, _ = env.reset(seed=3)
    stacked = np.stack([obs[a] for a in env.possible_agents])
    actions, _ = model.predict(stacked, deterministic=True)
    env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
    first = evaluate_deployment_policy(model, CFG.replace(max_steps=1), n_episodes=1, seed=3)
    np.testing.assert_array_equal(first.final_layouts[0], env.aebs_xy)


def test_hcmix_model_on_joint_env():
    hcmix = pytest.importorskip("sb3_hcmix.hcmix")
    model = hcmix.HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(CFG), seed=0, buffer_size=100)
    result = evaluate_deployment_policy(model, CFG, n_episodes=1)
    assert result.interface == "joint" and np.isfinite(result.deployment_ee_mbit_per_j).all()


def test_bad_inputs_are_rejected():
    other = make_iddpg(MultiAeBSParallelEnv(CFG.replace(n_aebs=4)), buffer_size=100)
    with pytest.raises(ValueError, match="observation space"):
        evaluate_deployment_policy(other, CFG, n_episodes=1)
    with pytest.raises(ValueError, match="interface"):
        evaluate_deployment_policy(make_iddpg(MultiAeBSParallelEnv(CFG), buffer_size=100), CFG, n_episodes=1, interface="joint")
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_deployment_policy(hover_policy, CFG, n_episodes=0)
    with pytest.raises(TypeError):
        evaluate_deployment_policy(42, CFG, n_episodes=1)


# ============================================================================================== references and scores
def test_normalized_score_is_zero_at_random_and_one_at_kmeans():
    assert normalized_score(2.0, 2.0, 3.0) == 0.0
    assert normalized_score(3.0, 2.0, 3.0) == 1.0
    assert normalized_score(4.0, 2.0, 3.0) == 2.0
    refs = reference_scores(CFG, seed=0, n_episodes=2, **CHEAP_REFS)
    result = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2, seed=0)
    at_random = dataclasses.replace(result, deployment_ee_mbit_per_j=refs.random_ee_mbit_per_j.copy())
    at_kmeans = dataclasses.replace(result, deployment_ee_mbit_per_j=refs.kmeans_ee_mbit_per_j.copy())
    np.testing.assert_allclose(score_deployment(at_random, refs).normalized_score, 0.0, atol=1e-12)
    np.testing.assert_allclose(score_deployment(at_kmeans, refs).normalized_score, 1.0, rtol=1e-12)
    scores = score_deployment(result, refs)
    np.testing.assert_allclose(
        scores.fraction_of_optimized, result.deployment_ee_mbit_per_j / refs.optimized_ee_mbit_per_j
    )
    assert set(scores.summary()) == {"deployment_ee_mbit_per_j", "fraction_of_optimized", "normalized_score",
                                     "fraction_of_optimized_objective"}
    # under "ee" the objective is the EE: the two fractions agree
    np.testing.assert_array_equal(scores.fraction_of_optimized_objective, scores.fraction_of_optimized)


def test_flying_to_the_kmeans_layout_scores_one():
    """End to end: a policy that ends on the k-means reference layout gets normalised score 1."""
    refs = reference_scores(SMALL_AREA, seed=0, n_episodes=1, **CHEAP_REFS)
    result = evaluate_deployment_policy(fly_to_layout_policy(refs.kmeans_layouts[0]), SMALL_AREA, n_episodes=1)
    np.testing.assert_allclose(result.final_layouts[0], refs.kmeans_layouts[0], atol=1e-9)
    assert score_deployment(result, refs).normalized_score[0] == pytest.approx(1.0, abs=1e-9)


def test_references_use_each_episodes_ues_and_tx_power_and_are_cached():
    refs = reference_scores(CFG, seed=5, n_episodes=2, **CHEAP_REFS)
    np.testing.assert_array_equal(refs.seeds, [5, 6])
    result = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2, seed=5)
    for k in range(2):
        ue, tx = result.ue_xy[k], result.tx_power_w[k]
        kmeans = hover_ee_mbit_per_j(refs.kmeans_layouts[k], ue, tx, CFG)
        assert refs.kmeans_ee_mbit_per_j[k] == pytest.approx(kmeans, rel=1e-12)
        optimized = hover_ee_mbit_per_j(refs.optimized_layouts[k], ue, tx, CFG)
        assert refs.optimized_ee_mbit_per_j[k] == pytest.approx(optimized, rel=1e-12)
    assert not np.array_equal(result.tx_power_w[0], result.tx_power_w[1])  # drawn per episode
    # The optimizer's start 0 is k-means and the search only improves: optimized >= k-means > 0.
    assert np.all(refs.optimized_ee_mbit_per_j >= refs.kmeans_ee_mbit_per_j * (1 - 1e-9))
    assert np.all(refs.random_ee_mbit_per_j > 0)
    hits = _episode_references.cache_info().hits
    again = reference_scores(CFG, seed=5, n_episodes=2, **CHEAP_REFS)
    assert _episode_references.cache_info().hits == hits + 2  # the optimizer did not run again
    np.testing.assert_array_equal(again.optimized_ee_mbit_per_j, refs.optimized_ee_mbit_per_j)
    skipped = reference_scores(CFG, seed=5, n_episodes=2, n_random_layouts=50, optimizer_starts=None)
    assert np.isnan(skipped.optimized_ee_mbit_per_j).all()
    np.testing.assert_array_equal(skipped.kmeans_ee_mbit_per_j, refs.kmeans_ee_mbit_per_j)
    np.testing.assert_array_equal(skipped.random_ee_mbit_per_j, refs.random_ee_mbit_per_j)


def test_scores_need_matching_episodes():
    refs = reference_scores(CFG, seed=0, n_episodes=2, n_random_layouts=20, optimizer_starts=None)
    result = evaluate_deployment_policy(hover_policy, CFG, n_episodes=2, seed=1)
    with pytest.raises(ValueError, match="seeds"):
        score_deployment(result, refs)
    other: EvaluationResult = evaluate_deployment_policy(hover_policy, CFG.replace(n_ues=21), n_episodes=2)
    with pytest.raises(ValueError, match="config"):
        score_deployment(other, refs)


# ============================================================================================== energy-aware heuristic
#: Small enough that every flight at the min-energy speed (~18 m/s) arrives: diagonal 424 m, 24 steps < 40.
HEURISTIC_CFG = CFG.replace(area_m=300.0, max_steps=40)


def test_energy_aware_policy_flies_at_the_min_energy_speed_then_hovers_on_the_sites():
    sites = np.array([[50.0, 50.0], [250.0, 60.0], [150.0, 260.0]])
    policy = energy_aware_policy(sites)
    v_step_m = min_energy_speed_mps(HEURISTIC_CFG) * HEURISTIC_CFG.dt_s
    env = MultiAeBSJointEnv(HEURISTIC_CFG)
    for seed in (0, 1):  # the same policy object re-assigns at the second reset
        obs, _ = env.reset(seed=seed)
        targets = sites[assign_sites(env.aebs_xy, sites)]
        done = False
        while not done:
            before = env.aebs_xy.copy()
            left_m = np.linalg.norm(targets - before, axis=1)
            obs, _, term, trunc, info = env.step(policy(obs, env))
            done = term or trunc
            assert info["collisions"] == 0
            speed_mps = np.linalg.norm(env.aebs_xy - before, axis=1) / HEURISTIC_CFG.dt_s
            np.testing.assert_allclose(speed_mps * HEURISTIC_CFG.dt_s, np.minimum(v_step_m, left_m), atol=1e-9)
        np.testing.assert_allclose(env.aebs_xy, targets, atol=1e-6)
        assert info["mean_speed_mps"] == 0.0  # hovering at the end
    result = evaluate_deployment_policy(energy_aware_policy(sites), HEURISTIC_CFG, n_episodes=2)
    for k in range(2):
        np.testing.assert_allclose(result.final_layouts[k],
                                   sites[assign_sites(result.initial_layouts[k], sites)], atol=1e-6)
    # hovering on the sites at the end: the deployment EE is the sites' hover EE
    expected = [hover_ee_mbit_per_j(result.final_layouts[k], result.ue_xy[k], result.tx_power_w[k], HEURISTIC_CFG)
                for k in range(2)]
    np.testing.assert_allclose(result.deployment_ee_mbit_per_j, expected, rtol=1e-12)


def test_reference_scores_report_the_heuristic_flights_on_the_same_episodes():
    refs = reference_scores(HEURISTIC_CFG, seed=3, n_episodes=2, **CHEAP_REFS)
    for sites_name, layouts in (("kmeans", refs.kmeans_layouts), ("optimized", refs.optimized_layouts)):
        episode = getattr(refs, f"heuristic_{sites_name}_episode_ee_mbit_per_j")
        deployment = getattr(refs, f"heuristic_{sites_name}_deployment_ee_mbit_per_j")
        for k, seed in enumerate((3, 4)):
            run = evaluate_deployment_policy(energy_aware_policy(layouts[k]), HEURISTIC_CFG, n_episodes=1, seed=seed)
            assert episode[k] == run.episode_ee_mbit_per_j[0]
            assert deployment[k] == run.deployment_ee_mbit_per_j[0]
            # every flight arrives in this small area: the deployment EE is that of the sites as assigned (each
            # AeBS keeps its own transmit power, so a permutation of the layout need not score the layout's EE)
            assigned = layouts[k][assign_sites(run.initial_layouts[0], layouts[k])]
            expected = hover_ee_mbit_per_j(assigned, run.ue_xy[0], run.tx_power_w[0], HEURISTIC_CFG)
            assert deployment[k] == pytest.approx(expected, rel=1e-9)
    assert np.all(refs.heuristic_kmeans_episode_ee_mbit_per_j < refs.heuristic_kmeans_deployment_ee_mbit_per_j)
    assert "heuristic_kmeans_episode_ee_mbit_per_j" in refs.summary()
    skipped = reference_scores(HEURISTIC_CFG, seed=3, n_episodes=2, n_random_layouts=50, optimizer_starts=None)
    assert np.isnan(skipped.heuristic_optimized_episode_ee_mbit_per_j).all()
    assert np.isnan(skipped.heuristic_optimized_deployment_ee_mbit_per_j).all()
    np.testing.assert_array_equal(skipped.heuristic_kmeans_episode_ee_mbit_per_j,
                                  refs.heuristic_kmeans_episode_ee_mbit_per_j)


def test_heuristic_episode_ee_on_the_default_config():
    """Measured on the default config, the 10 evaluation episodes of the CLI (reset seeds 100000-100009):
    min-energy flight to the assigned k-means sites 2.91 Mbit/J, fly_to_layout_policy at full speed in index order
    2.46, full speed to the assigned sites 3.11 (docs/DESIGN.md). The assignment is what beats index order; the
    min-energy speed does not maximise the episode EE (the capacity en route matters more than the flight power)."""
    config = AeBSConfig()
    seed = 100_000
    refs = reference_scores(config, seed=seed, n_episodes=10, n_random_layouts=20, optimizer_starts=None)
    heuristic = refs.heuristic_kmeans_episode_ee_mbit_per_j
    index_order, assigned_full_speed = [], []
    env = MultiAeBSJointEnv(config)
    for k in range(10):
        sites = refs.kmeans_layouts[k]
        run = evaluate_deployment_policy(fly_to_layout_policy(sites), config, n_episodes=1, seed=seed + k)
        index_order.append(run.episode_ee_mbit_per_j[0])
        env.reset(seed=seed + k)
        targets = sites[assign_sites(env.aebs_xy, sites)]
        run = evaluate_deployment_policy(fly_to_layout_policy(targets), config, n_episodes=1, seed=seed + k)
        assigned_full_speed.append(run.episode_ee_mbit_per_j[0])
    assert np.mean(heuristic) > np.mean(index_order)
    assert np.mean(assigned_full_speed) > np.mean(heuristic)
