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
