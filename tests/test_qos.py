"""Per-user QoS (issue 20): the metrics against hand-computed values, the objective, and the references under it."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from env import AeBSConfig, MultiAeBSJointEnv, qos
from env import references as refs
from env.evaluation import evaluate_deployment_policy, fly_to_layout_policy, reference_scores
from env.physics import evaluate_deployment

SMALL = AeBSConfig(n_aebs=3, n_ues=12, max_steps=5)


# ============================================================================================== the metrics
def test_jain_index_is_one_for_equal_rates_and_one_over_u_when_one_ue_has_all() -> None:
    assert qos.jain_index(np.full(7, 3e6)) == pytest.approx(1.0, rel=1e-15)
    one = np.zeros(8)
    one[3] = 5e7
    assert qos.jain_index(one) == pytest.approx(1 / 8, rel=1e-15)
    # two of four share everything equally: (2x)^2 / (4 * 2x^2) = 1/2
    assert qos.jain_index(np.array([0.0, 1.0, 0.0, 1.0])) == pytest.approx(0.5)
    # batched over leading axes; all-zero rates are equal rates (index 1, not NaN)
    batch = qos.jain_index(np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 3.0], [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(batch, [1.0, 1 / 3, 1.0])


def test_quantiles_interpolate_between_order_statistics() -> None:
    rates = np.arange(101.0) * 1e6  # 0, 1, ..., 100 Mbit/s in shuffled order
    rates = np.random.default_rng(0).permutation(rates)
    assert qos.rate_quantile(rates, 0.5) == pytest.approx(50e6)
    assert qos.rate_quantile(rates, qos.EDGE_QUANTILE) == pytest.approx(5e6)
    # four values: the 5th percentile lies 15 % of the way from the smallest to the second (linear, numpy's rule)
    assert qos.rate_quantile(np.array([10.0, 20.0, 30.0, 40.0]), 0.05) == pytest.approx(11.5)
    with pytest.raises(ValueError, match=r"q must be in \[0, 1\], got 1.5"):
        qos.rate_quantile(rates, 1.5)


def test_coverage_counts_a_ue_exactly_at_the_minimum_and_not_one_just_below() -> None:
    r_min = 10e6
    rates = np.array([r_min, np.nextafter(r_min, 0.0), 2 * r_min, 0.0])
    assert qos.coverage(rates, r_min) == 0.5
    assert qos.coverage(rates, 0.0) == 1.0
    # the relative shortfall: 0 at the minimum, ~0 just below, 1 at zero rate; mean over the UEs
    assert qos.rate_shortfall(rates, r_min) == pytest.approx((0.0 + 1.1e-16 + 0.0 + 1.0) / 4, abs=1e-15)
    assert qos.rate_shortfall(np.array([5e6, 20e6]), r_min) == pytest.approx(0.25)
    assert qos.rate_shortfall(rates, 0.0) == 0.0


def test_below_min_per_aebs_counts_each_servers_starved_ues() -> None:
    association = np.array([[0, 0, 1, 2, 2], [1, 1, 1, 1, 0]])
    rates = np.array([[1.0, 20.0, 5.0, 30.0, 2.0], [1.0, 1.0, 50.0, 1.0, 1.0]])
    np.testing.assert_array_equal(qos.below_min_per_aebs(association, rates, 3, 10.0), [[1, 1, 1], [1, 3, 0]])


def test_deployment_metrics_carry_the_per_user_metrics_of_their_rates() -> None:
    """A hand-placed layout: one AeBS right above a UE, everything from the same per-UE rates of Eq. (6)."""
    ue = np.array([[100.0, 100.0], [1900.0, 1900.0], [1000.0, 1000.0], [110.0, 100.0]])
    aebs = np.array([[100.0, 100.0], [1000.0, 1000.0], [1500.0, 200.0]])
    tx = np.full(3, 20.0)
    m = evaluate_deployment(aebs, ue, tx, SMALL.replace(n_ues=4))
    r = m.ue_rate_bps
    assert r[0] > r[1]  # the UE under its AeBS against the one 1.3 km from any
    assert float(m.jain_index) == pytest.approx(r.sum() ** 2 / (4 * (r**2).sum()))
    assert float(m.median_rate_bps) == pytest.approx(np.median(r))
    assert float(m.p5_rate_bps) == pytest.approx(np.percentile(r, 5))
    assert float(m.coverage) == np.mean(r >= 10e6)
    assert float(m.rate_shortfall) == pytest.approx(np.mean(np.maximum(0.0, 1.0 - r / 10e6)))
    # batched: each layout's numbers are those it gets alone
    batch = evaluate_deployment(np.stack([aebs, aebs[::-1]]), ue, tx, SMALL.replace(n_ues=4))
    assert float(batch.jain_index[0]) == float(m.jain_index) and batch.coverage.shape == (2,)


# ============================================================================================== the objective
@pytest.mark.parametrize(("field", "value", "message"), [
    ("objective", "qos", r"objective must be one of \['ee', 'ee_qos'\], got 'qos'"),
    ("min_rate_bps", -1.0, r"min_rate_bps must be >= 0.0, got -1.0"),
    ("min_rate_bps", float("inf"), r"min_rate_bps must be finite, got inf"),
    ("qos_penalty_mbit_per_j", float("nan"), r"qos_penalty_mbit_per_j must be finite, got nan"),
])
def test_the_objective_is_validated(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        AeBSConfig(**{field: value})


def _rollout_fingerprint(config: AeBSConfig) -> str:
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    values = [obs.astype(np.float64).sum()]
    for _ in range(50):
        obs, reward, _term, _trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        values += [reward, obs.astype(np.float64).sum(), info["hover_ee_mbit_per_j"]]
    return hashlib.sha256(np.round(np.array(values), 9).tobytes()).hexdigest()[:16]


def test_objective_ee_is_the_paper_reward_unchanged() -> None:
    """The fingerprints were taken before the objective existed (rewards, observations and hover EE of a fixed-seed
    rollout, to 9 decimals), and the reward is exactly the EE in Mbit/J minus the collision penalty."""
    assert _rollout_fingerprint(AeBSConfig()) == "66baaa4e8127c38e"
    assert _rollout_fingerprint(AeBSConfig(resample_ues=True, obs_mode="paper", n_aebs=4, n_ues=30)) == "77640fb4c121c90a"
    env = MultiAeBSJointEnv(SMALL)
    env.reset(seed=1)
    _obs, reward, *_rest, info = env.step(np.zeros(env.action_space.shape))
    assert reward == env.sim.metrics.energy_efficiency * 1e-6 - SMALL.collision_penalty * info["collisions"]


def test_ee_qos_penalises_a_layout_that_leaves_a_ue_below_the_minimum() -> None:
    """Two UEs, one AeBS on each: both get over 1 Gbit/s; move one AeBS 1.5 km off and its UE falls to ~150 Mbit/s,
    below a 300 Mbit/s minimum."""
    cfg = AeBSConfig(n_aebs=2, n_ues=2, objective="ee_qos", min_rate_bps=300e6)
    ue = np.array([[500.0, 500.0], [1500.0, 1500.0]])
    tx = np.full(2, 20.0)
    served = evaluate_deployment(np.array([[500.0, 500.0], [1500.0, 1500.0]]), ue, tx, cfg)
    starved = evaluate_deployment(np.array([[500.0, 500.0], [500.0, 1900.0]]), ue, tx, cfg)
    assert float(served.coverage) == 1.0 and float(served.rate_shortfall) == 0.0
    assert float(starved.coverage) == 0.5 and float(starved.rate_shortfall) > 0.0
    penalty = cfg.qos_penalty_mbit_per_j * 1e6 * float(starved.rate_shortfall)
    assert float(qos.objective_value(starved.energy_efficiency, starved.rate_shortfall, cfg)) == pytest.approx(
        float(starved.energy_efficiency) - penalty)
    assert float(qos.objective_value(served.energy_efficiency, served.rate_shortfall, cfg)) == float(
        served.energy_efficiency)
    # the same layouts under "ee": no penalty
    assert qos.objective_value(starved.energy_efficiency, starved.rate_shortfall, cfg.replace(objective="ee")) is \
        starved.energy_efficiency


def test_ee_qos_reward_and_state_follow_the_objective() -> None:
    cfg = SMALL.replace(objective="ee_qos", min_rate_bps=200e6, collision_penalty=0.0)
    env = MultiAeBSJointEnv(cfg)
    obs, _ = env.reset(seed=2)
    assert env.observation_space.shape == obs.shape == (3 * cfg.agent_obs_dim + cfg.state_dim,)
    assert cfg.state_dim == SMALL.state_dim + 3  # the share of each AeBS's UEs below the minimum
    _obs, reward, *_rest, info = env.step(np.zeros(env.action_space.shape))
    m = env.sim.metrics
    assert float(m.coverage) < 1.0  # 200 Mbit/s: somebody misses it
    assert reward == pytest.approx(float(m.energy_efficiency) * 1e-6 - 100.0 * float(m.rate_shortfall), rel=1e-12)
    assert info["coverage"] == float(m.coverage) and info["rate_shortfall"] == float(m.rate_shortfall)
    below = qos.below_min_per_aebs(m.association, m.ue_rate_bps, 3, cfg.min_rate_bps)
    state = env.sim.state()
    np.testing.assert_allclose(state[4 * 3 : 5 * 3], below / cfg.n_ues, rtol=1e-6)


# ============================================================================================== references
def test_kmeans_snapped_puts_each_aebs_on_a_ue_apart_from_the_others() -> None:
    ue = refs.sample_ues(SMALL, 0)
    xy = refs.kmeans_snapped_layout(ue, SMALL, 1)
    d = np.linalg.norm(xy[:, None] - ue[None], axis=-1).min(axis=1)
    assert xy.shape == (3, 2) and np.all(d <= SMALL.min_separation_m)  # on (or nudged next to) a UE
    pair = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(3, 1)]
    assert np.all(pair >= SMALL.min_separation_m)


def test_optimizer_under_ee_qos_returns_a_feasible_layout_where_one_exists() -> None:
    cfg = AeBSConfig(n_aebs=3, n_ues=30, objective="ee_qos", min_rate_bps=10e6)
    ue = refs.sample_ues(cfg, 0)
    tx = refs.sample_tx_power(cfg, 5)
    unconstrained = refs.optimize_layout(ue, tx, cfg.replace(objective="ee"), 0, n_starts=4)
    constrained = refs.optimize_layout(ue, tx, cfg, 0, n_starts=4)
    assert not unconstrained.feasible  # the EE optimum starves somebody on this layout ...
    assert constrained.feasible and constrained.coverage == 1.0  # ... the constrained one serves everybody
    m = evaluate_deployment(constrained.layout, ue, tx, cfg)
    assert float(m.coverage) == 1.0 and constrained.energy_efficiency == pytest.approx(float(m.energy_efficiency))
    assert constrained.objective_bit_per_j == constrained.energy_efficiency  # no penalty on a feasible layout
    assert constrained.energy_efficiency <= unconstrained.energy_efficiency * (1 + 1e-9)


def test_optimizer_reports_infeasibility_where_no_layout_serves_everybody() -> None:
    """1 Gbit/s for each of 15 UEs is beyond any layout (150 MHz of band): the result says so, and is the layout of
    least shortfall it found, not an error."""
    cfg = AeBSConfig(n_aebs=3, n_ues=15, objective="ee_qos", min_rate_bps=1e9)
    ue = refs.sample_ues(cfg, 4)
    tx = refs.sample_tx_power(cfg, 5)
    res = refs.optimize_layout(ue, tx, cfg, 0, n_starts=3)
    assert not res.feasible and res.coverage < 1.0 and 0.0 < res.rate_shortfall < 1.0
    assert res.objective_bit_per_j < res.energy_efficiency
    random_shortfall = evaluate_deployment(refs.random_layouts(cfg, 0, 50), ue, tx, cfg).rate_shortfall
    assert res.rate_shortfall <= random_shortfall.min()


def test_references_and_evaluation_report_what_each_user_gets() -> None:
    cfg = SMALL.replace(objective="ee_qos")
    scores = reference_scores(cfg, n_episodes=2, n_random_layouts=20, optimizer_starts=2)
    for ref in ("random", "kmeans", "kmeans_snapped", "kmeans_snapped_best", "optimized", "heuristic_kmeans_snapped"):
        for metric in ("coverage", "jain_index", "median_rate_mbps", "p5_rate_mbps", "objective_mbit_per_j"):
            assert scores.per_user[f"{ref}_{metric}"].shape == (2,), (ref, metric)
    assert np.all(scores.kmeans_snapped_ee_mbit_per_j > 0) and scores.kmeans_snapped_layouts.shape == (2, 3, 2)
    # the evaluation protocol scores the snapped layout as the references did
    result = evaluate_deployment_policy(fly_to_layout_policy(scores.kmeans_snapped_layouts[0]), cfg, n_episodes=1)
    final = evaluate_deployment(result.final_layouts[0], result.ue_xy[0], result.tx_power_w[0], cfg)
    assert result.deployment_coverage[0] == float(final.coverage)
    assert result.deployment_p5_rate_mbps[0] == pytest.approx(float(final.p5_rate_bps) * 1e-6)
    expected = float(final.energy_efficiency) * 1e-6 - cfg.qos_penalty_mbit_per_j * float(final.rate_shortfall)
    assert result.deployment_objective_mbit_per_j[0] == pytest.approx(expected)


@pytest.mark.parametrize("objective", ["ee", "ee_qos"])
def test_the_best_snapped_reference_is_the_objectives_choice_among_k_means_snappeds_restarts(objective) -> None:
    """The "kmeans_snapped_best" reference is kmeans_snapped_layout(select="objective") at the episode's powers on
    the restarts k-means snapped drew: never below k-means snapped in the objective, and above it on some episode;
    k-means snapped still draws its own stream, untouched by the new reference."""
    from env.evaluation.references import _REFERENCE_SALT, _episode_state

    cfg = AeBSConfig(n_aebs=4, n_ues=40, objective=objective)
    scores = reference_scores(cfg, seed=7, n_episodes=4, n_random_layouts=10, optimizer_starts=None)
    best = scores.per_user["kmeans_snapped_best_objective_mbit_per_j"]
    plain = scores.per_user["kmeans_snapped_objective_mbit_per_j"]
    assert np.all(best >= plain - 1e-12) and np.any(best > plain + 1e-9)
    for i, episode in enumerate(scores.seeds.tolist()):
        ue, tx = _episode_state(cfg, episode)
        stream = np.random.SeedSequence([_REFERENCE_SALT, episode]).spawn(4)[3]
        np.testing.assert_array_equal(scores.kmeans_snapped_layouts[i],
                                      refs.kmeans_snapped_layout(ue, cfg, np.random.default_rng(stream)))
        expected = refs.kmeans_snapped_layout(ue, cfg, np.random.default_rng(stream), select="objective",
                                              tx_power_w=tx)
        np.testing.assert_array_equal(scores.kmeans_snapped_best_layouts[i], expected)
        ee = float(evaluate_deployment(expected, ue, tx, cfg).energy_efficiency) * 1e-6
        assert scores.kmeans_snapped_best_ee_mbit_per_j[i] == pytest.approx(ee, rel=1e-12)
    assert np.all(scores.kmeans_snapped_best_wall_s > 0)
