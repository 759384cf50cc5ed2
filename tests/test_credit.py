"""Each AeBS's marginal contribution (``env.credit``): checked against evaluating the reduced layouts one by one."""

from __future__ import annotations

import numpy as np
import pytest

from env import AeBSConfig
from env.credit import marginal_contributions
from env.physics import evaluate_deployment
from env.qos import objective_value

CFG = AeBSConfig(n_aebs=4, n_ues=40)


def _layout(seed: int, m: int = 4):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, CFG.area_m, (m, 2)), rng.uniform(0, CFG.area_m, (CFG.n_ues, 2)), rng.uniform(1, 3, m)


@pytest.mark.parametrize("objective", ["ee", "ee_qos"])
def test_the_contribution_is_the_objective_minus_the_objective_without_that_aebs(objective: str) -> None:
    cfg = CFG.replace(objective=objective)
    aebs, ue, tx = _layout(0)
    speed = np.array([0.0, 5.0, 18.0, 30.0])
    got = marginal_contributions(aebs, ue, tx, cfg, speed)
    full = evaluate_deployment(aebs, ue, tx, cfg, speed)
    for m in range(4):
        keep = [j for j in range(4) if j != m]
        without = evaluate_deployment(aebs[keep], ue, tx[keep], cfg, speed[keep])
        want = objective_value(full.energy_efficiency, full.rate_shortfall, cfg) \
            - objective_value(without.energy_efficiency, without.rate_shortfall, cfg)
        np.testing.assert_allclose(got[m], want, rtol=1e-12)


def test_many_layouts_in_one_call_equal_one_at_a_time() -> None:
    layouts = [_layout(s) for s in range(3)]
    aebs = np.stack([a for a, _, _ in layouts])
    ue = np.stack([u for _, u, _ in layouts])
    tx = np.stack([t for _, _, t in layouts])
    batched = marginal_contributions(aebs, ue, tx, CFG)
    assert batched.shape == (3, 4)
    for k, (a, u, t) in enumerate(layouts):
        np.testing.assert_allclose(batched[k], marginal_contributions(a, u, t, CFG), rtol=1e-12)
    shared_ues = marginal_contributions(aebs, ue[0], tx, CFG)  # one UE layout broadcast over the layouts
    np.testing.assert_allclose(shared_ues[0], batched[0], rtol=1e-12)


def test_an_aebs_that_alone_serves_a_far_user_is_worth_more_under_the_qos_objective() -> None:
    """Hand-placed: AeBS 0 over a cluster of 39 UEs, AeBS 1 over one UE 1.5 km away. Without AeBS 1 that UE is served
    from afar, below the minimum rate: the shortfall penalty makes AeBS 1 count for more under ``ee_qos``."""
    cfg = AeBSConfig(n_aebs=2, n_ues=40)
    rng = np.random.default_rng(1)
    ue = np.vstack([500.0 + rng.normal(0.0, 20.0, (39, 2)), [[1800.0, 1800.0]]])
    aebs, tx = np.array([[500.0, 500.0], [1800.0, 1800.0]]), np.full(2, 2.0)
    without_far = evaluate_deployment(aebs[:1], ue, tx[:1], cfg)
    assert without_far.ue_rate_bps[-1] < cfg.min_rate_bps  # the far user starves without its AeBS
    ee = marginal_contributions(aebs, ue, tx, cfg)
    qos = marginal_contributions(aebs, ue, tx, cfg.replace(objective="ee_qos"))
    full = evaluate_deployment(aebs, ue, tx, cfg)
    penalty = cfg.qos_penalty_mbit_per_j * 1e6 * (without_far.rate_shortfall - full.rate_shortfall)
    assert qos[1] > ee[1]
    np.testing.assert_allclose(qos[1] - ee[1], penalty, rtol=1e-9)  # exactly the shortfall it prevents, priced


def test_bad_input_is_a_clear_error() -> None:
    aebs, ue, tx = _layout(0)
    with pytest.raises(ValueError, match=r"aebs_xy must have shape \(\.\.\., M, 2\) with M >= 2"):
        marginal_contributions(aebs[:1], ue, tx[:1], CFG)
    with pytest.raises(ValueError, match="tx_power_w"):
        marginal_contributions(aebs, ue, tx[:3], CFG)


# ---------------------------------------------------------------------------------------------- the env option
SMALL = AeBSConfig(n_aebs=4, n_ues=30, max_steps=4, collision_penalty=0.5, boundary_penalty=0.1)


def _actions(steps: int, m: int = 4) -> np.ndarray:
    return np.random.default_rng(7).uniform(-1.0, 1.0, (steps, m, 2))


def test_the_simulator_rewards_each_agent_with_its_contribution_minus_the_team_penalties() -> None:
    from env.simulator import AeBSSimulator

    cfg = SMALL.replace(agent_reward="difference", max_step_m=400.0)  # long moves: some reach the boundary
    sim = AeBSSimulator(cfg)
    sim.reset(np.random.default_rng(0))
    clipped = 0
    for action in np.random.default_rng(1).uniform(-1.0, 1.0, (12, 4, 2)):
        out = sim.step(action)
        want = marginal_contributions(sim.aebs_xy, sim.ue_xy, sim.tx_power_w, cfg, out.speed_mps) * 1e-6
        np.testing.assert_array_equal(out.marginal_contribution_mbit_per_j, want)
        penalties = cfg.collision_penalty * out.collisions + cfg.boundary_penalty * out.clipped_m / 100.0
        np.testing.assert_allclose(out.agent_reward, want - penalties, rtol=0, atol=1e-12)
        assert sim.info(out)["marginal_contribution_mbit_per_j"] == want.tolist()
        clipped += out.clipped_m > 0
    assert clipped  # the boundary term was exercised


def test_the_parallel_env_gives_every_agent_its_own_reward_and_the_joint_envs_keep_the_team_reward() -> None:
    from env import MultiAeBSJointEnv, MultiAeBSParallelEnv
    from env.vec_env import AeBSVecEnv

    base = SMALL.replace(boundary_penalty=0.0)  # the infos carry the collisions, not the clipped distance
    cfg = base.replace(agent_reward="difference")
    par, joint, shared = MultiAeBSParallelEnv(cfg), MultiAeBSJointEnv(cfg), MultiAeBSJointEnv(base)
    vec = AeBSVecEnv(cfg, n_envs=2)
    vec.seed(5)
    par.reset(seed=5)
    joint.reset(seed=5)
    shared.reset(seed=5)
    vec.reset()
    for action in _actions(cfg.max_steps):
        _, rewards, _, _, infos = par.step({a: action[i] for i, a in enumerate(par.possible_agents)})
        _, team, _, _, info = joint.step(action.ravel())
        _, team_shared, _, _, info_shared = shared.step(action.ravel())
        _, vec_rewards, _, vec_infos = vec.step(np.stack([action.ravel()] * 2))
        penalties = cfg.collision_penalty * info["collisions"]
        np.testing.assert_allclose(list(rewards.values()),
                                   np.array(info["marginal_contribution_mbit_per_j"]) - penalties, atol=1e-12)
        assert [infos[a]["marginal_contribution_mbit_per_j"] for a in par.possible_agents] \
            == info["marginal_contribution_mbit_per_j"]
        assert team == team_shared  # the team reward does not depend on the agents' rewards
        assert {k: v for k, v in info.items() if k != "marginal_contribution_mbit_per_j"} == info_shared
        assert "marginal_contribution_mbit_per_j" not in info_shared  # no cost under the default
        # the batched env: copy 0 (seeded 5, as the others) goes through the same values bit for bit
        assert vec_infos[0]["marginal_contribution_mbit_per_j"] == info["marginal_contribution_mbit_per_j"]
        assert vec_rewards[0] == np.float32(team)
        assert len(vec_infos[1]["marginal_contribution_mbit_per_j"]) == cfg.n_aebs


def test_the_agent_reward_option_is_validated() -> None:
    with pytest.raises(ValueError, match="agent_reward"):
        AeBSConfig(agent_reward="individual")
    with pytest.raises(ValueError, match="n_aebs >= 2"):
        AeBSConfig(n_aebs=1, agent_reward="difference")
