"""UE layouts as data (issue 9): the hotspot distribution, ``reset(options={"ue_xy": ...})`` on both front ends, and
the references on any layout."""

from __future__ import annotations

import numpy as np
import pytest

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from env import references as refs
from env.physics import evaluate_deployment
from env.sampling import check_ue_layout, sample_hotspot_ues, sample_ues

SMALL = AeBSConfig(n_aebs=3, n_ues=20)
HOT = AeBSConfig(ue_distribution="hotspots", n_ues=400, n_hotspots=4, hotspot_spread_m=60.0, hotspot_fraction=0.7)


# ============================================================================================== config
@pytest.mark.parametrize(
    "changes, error, match",
    [
        ({"ue_distribution": "gaussian"}, ValueError, "ue_distribution must be one of"),
        ({"ue_distribution": 1}, TypeError, "ue_distribution must be a str"),
        ({"n_hotspots": 0}, ValueError, "n_hotspots must be >= 1"),
        ({"n_hotspots": 1001}, ValueError, r"n_hotspots must be in \[1, 1000\]"),
        ({"n_hotspots": 2.0}, TypeError, "n_hotspots must be an int"),
        ({"hotspot_spread_m": 0.0}, ValueError, "hotspot_spread_m must be > 0"),
        ({"hotspot_spread_m": 2500.0, "ue_distribution": "hotspots"}, ValueError,
         r"hotspot_spread_m must be in \(0, area_m=2000.0\]"),
        ({"hotspot_spread_m": float("nan")}, ValueError, "hotspot_spread_m must be finite"),
        ({"hotspot_fraction": -0.1}, ValueError, "hotspot_fraction must be >= 0"),
        ({"hotspot_fraction": 1.5}, ValueError, r"hotspot_fraction must be in \[0, 1\]"),
    ],
)
def test_hotspot_fields_are_validated(changes, error, match) -> None:
    with pytest.raises(error, match=match):
        AeBSConfig(**changes)


def test_default_distribution_is_the_papers_uniform_draw() -> None:
    cfg = AeBSConfig()
    assert cfg.ue_distribution == "uniform"
    expected = np.random.default_rng(7).uniform(0.0, cfg.area_m, size=(cfg.n_ues, 2))
    np.testing.assert_array_equal(sample_ues(cfg, np.random.default_rng(7)), expected)
    assert AeBSConfig.from_dict(HOT.to_dict()) == HOT


# ============================================================================================== hotspot statistics
def test_hotspot_sampling_matches_the_config() -> None:
    offsets, fractions = [], []
    for seed in range(50):
        xy, centres, label = sample_hotspot_ues(HOT, np.random.default_rng(seed))
        assert xy.shape == (HOT.n_ues, 2) and centres.shape == (HOT.n_hotspots, 2)
        assert np.all((xy >= 0.0) & (xy <= HOT.area_m))
        fractions.append(np.mean(label >= 0))
        hot = label >= 0
        offsets.append(xy[hot] - centres[label[hot]])
        # the public draw is the same layout
        np.testing.assert_array_equal(sample_ues(HOT, np.random.default_rng(seed)), xy)
    assert np.allclose(fractions, round(0.7 * 400) / 400)  # exactly the configured count in every layout
    off = np.concatenate(offsets)
    assert np.abs(off.mean(axis=0)).max() < 0.05 * HOT.hotspot_spread_m
    np.testing.assert_allclose(off.std(axis=0), HOT.hotspot_spread_m, rtol=0.03)
    # the background is uniform: its mean is near the centre of the area
    xy, _, label = sample_hotspot_ues(HOT.replace(hotspot_fraction=0.0), np.random.default_rng(0))
    assert np.all(label == -1)
    np.testing.assert_allclose(xy.mean(axis=0), HOT.area_m / 2, rtol=0.1)


def test_hotspots_are_clustered_and_stay_inside_with_a_wide_spread() -> None:
    wide = HOT.replace(hotspot_spread_m=1500.0, n_ues=2000)  # most raw draws leave the area: redrawn
    xy = sample_ues(wide, np.random.default_rng(1))
    assert np.all((xy >= 0.0) & (xy <= wide.area_m))
    # clustered layouts are far less spread than uniform ones
    tight = sample_ues(HOT.replace(n_hotspots=1, hotspot_fraction=1.0), np.random.default_rng(2))
    assert tight.std(axis=0).max() < 2 * HOT.hotspot_spread_m


def test_resampled_hotspot_layouts_change_per_reset_and_reproduce_per_seed() -> None:
    env = MultiAeBSJointEnv(AeBSConfig(n_aebs=3, n_ues=50, ue_distribution="hotspots", resample_ues=True))
    env.reset(seed=4)
    first = env.ue_xy.copy()
    env.reset(seed=5)
    assert not np.array_equal(first, env.ue_xy)
    env.reset(seed=4)
    np.testing.assert_array_equal(first, env.ue_xy)


# ============================================================================================== reset(options)
@pytest.mark.parametrize("front_end", [MultiAeBSJointEnv, MultiAeBSParallelEnv])
@pytest.mark.parametrize("resample", [False, True])
def test_reset_with_a_given_layout_round_trips(front_end, resample) -> None:
    cfg = SMALL.replace(resample_ues=resample)
    env = front_end(cfg)
    env.reset(seed=3)
    aebs, tx, own_ues = env.aebs_xy.copy(), env.tx_power_w.copy(), env.ue_xy.copy()
    given = np.random.default_rng(11).uniform(0.0, cfg.area_m, size=(cfg.n_ues, 2))
    given[0] = [0.0, cfg.area_m]  # the boundary is inside
    env.reset(seed=3, options={"ue_xy": given.tolist()})
    np.testing.assert_array_equal(env.ue_xy, given)
    # the layout replaces only the UEs: the seed's initial positions and powers are unchanged
    np.testing.assert_array_equal(env.aebs_xy, aebs)
    np.testing.assert_array_equal(env.tx_power_w, tx)
    given[1] = [5.0, 5.0]  # a copy was taken
    assert env.ue_xy[1].tolist() != [5.0, 5.0]
    # the physics and the state see the given layout
    metrics = evaluate_deployment(env.aebs_xy, env.ue_xy, env.tx_power_w, cfg)
    info = env.sim.info()
    assert info["capacity_mbps"] == pytest.approx(float(metrics.capacity_bps) * 1e-6, rel=1e-12)
    hist = env.state()[-100:]
    assert hist.sum() == pytest.approx(1.0)
    # the next reset without options goes back to the config's rule
    env.reset(seed=3)
    np.testing.assert_array_equal(env.ue_xy, own_ues)


def test_joint_and_parallel_env_agree_on_a_given_layout() -> None:
    given = sample_ues(HOT.replace(n_ues=SMALL.n_ues), np.random.default_rng(0))
    joint, par = MultiAeBSJointEnv(SMALL), MultiAeBSParallelEnv(SMALL)
    obs_j, _ = joint.reset(seed=1, options={"ue_xy": given})
    obs_p, _ = par.reset(seed=1, options={"ue_xy": given})
    n = SMALL.n_aebs * SMALL.agent_obs_dim
    np.testing.assert_array_equal(obs_j[:n], np.concatenate([obs_p[a] for a in par.agents]))
    np.testing.assert_array_equal(obs_j[n:], par.state())


@pytest.mark.parametrize("front_end", [MultiAeBSJointEnv, MultiAeBSParallelEnv])
@pytest.mark.parametrize(
    "options, match",
    [
        ({"ue_xy": np.zeros((19, 2))}, r"must have shape \(20, 2\)"),
        ({"ue_xy": np.zeros((20, 3))}, r"must have shape \(20, 2\)"),
        ({"ue_xy": np.zeros(40)}, r"must have shape \(20, 2\)"),
        ({"ue_xy": np.full((20, 2), np.nan)}, "must be finite"),
        ({"ue_xy": np.full((20, 2), 2000.5)}, r"inside the area \[0, 2000\]\^2 m, got 20 UEs outside"),
        ({"ue_xy": -np.ones((20, 2))}, "inside the area"),
        ({"ue_xy": np.zeros((20, 2), dtype=complex)}, "complex"),
        ({"ue_xy": [["a", "b"]] * 20}, "numeric array"),
    ],
)
def test_bad_layouts_are_refused_and_leave_the_env_alone(front_end, options, match) -> None:
    env = front_end(SMALL)
    env.reset(seed=0)
    before = env.ue_xy.copy()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=1, options=options)
    np.testing.assert_array_equal(env.ue_xy, before)
    with pytest.raises(TypeError, match="options must be a dict"):
        env.reset(options=[("ue_xy", before)])


def test_check_ue_layout_names_the_parameter() -> None:
    with pytest.raises(ValueError, match=r"^layout must have shape"):
        check_ue_layout(SMALL, np.zeros((2, 2)), name="layout")


# ============================================================================================== references
@pytest.mark.parametrize("kind", ["hotspots", "one point", "measured"])
def test_references_accept_any_layout(kind) -> None:
    cfg = AeBSConfig(n_aebs=4, n_ues=60)
    rng = np.random.default_rng(0)
    if kind == "hotspots":
        ue = sample_ues(cfg.replace(ue_distribution="hotspots", n_hotspots=2, hotspot_spread_m=30.0), rng)
    elif kind == "one point":  # degenerate: every UE at the same spot (k-means has empty clusters to repair)
        ue = np.full((cfg.n_ues, 2), 700.0)
    else:
        ue = rng.uniform(0.0, 500.0, size=(cfg.n_ues, 2))  # a corner of the area only
    tx = refs.sample_tx_power(cfg, rng)
    random_ee = refs.mean_random_ee(ue, tx, cfg, 1, n_layouts=50)
    km = refs.kmeans_layout(ue, cfg, 2)
    km_ee = float(evaluate_deployment(km, ue, tx, cfg).energy_efficiency)
    opt = refs.optimize_layout(ue, tx, cfg, 3, n_starts=2)
    assert np.all(np.isfinite([random_ee, km_ee, opt.energy_efficiency]))
    # all UEs at one spot: k-means stacks every AeBS over it and they interfere, random layouts can do better
    assert km_ee > random_ee or kind == "one point"
    assert opt.energy_efficiency >= km_ee * (1 - 1e-12)
    d = np.linalg.norm(km[:, None] - km[None], axis=-1)[~np.eye(4, dtype=bool)]
    assert d.min() >= cfg.min_separation_m - 1e-9


# ============================================================================================== held-out layouts
def test_held_out_config_and_its_refusals() -> None:
    from env.evaluation import held_out_config

    cfg = AeBSConfig(n_aebs=3, n_ues=20)
    held = held_out_config(cfg, "hotspots")
    assert (held.resample_ues, held.ue_distribution, held.state_dim) == (True, "hotspots", cfg.state_dim)
    with pytest.raises(ValueError, match=r"distribution must be one of \['uniform', 'hotspots'\], got 'grid'"):
        held_out_config(cfg, "grid")
    with pytest.raises(ValueError, match="global state carries the UE histogram"):
        held_out_config(cfg.replace(obs_mode="paper"), "uniform")
    assert held_out_config(cfg.replace(obs_mode="paper", resample_ues=True), "uniform").obs_mode == "paper"


def test_evaluate_held_out_scores_fresh_layouts_of_each_distribution() -> None:
    from env.evaluation import HELD_OUT_SEED, evaluate_held_out, hover_policy

    cfg = AeBSConfig(n_aebs=3, n_ues=30, max_steps=4)
    out = evaluate_held_out(hover_policy, cfg, n_episodes=3, n_random_layouts=20, optimizer_starts=None)
    assert set(out) == {"uniform", "hotspots"}
    fixed = MultiAeBSJointEnv(cfg).ue_xy
    for dist, held in out.items():
        assert held.result.config.ue_distribution == dist
        np.testing.assert_array_equal(held.result.seeds, HELD_OUT_SEED + np.arange(3))
        layouts = held.result.ue_xy
        assert not np.array_equal(layouts[0], layouts[1])  # a fresh layout per episode
        assert not any(np.array_equal(layout, fixed) for layout in layouts)  # never the training layout
        # the references were computed on exactly those layouts
        np.testing.assert_array_equal(held.references.seeds, held.result.seeds)
        assert np.all(np.isfinite(held.scores.normalized_score))
        assert np.all(held.result.inference_wall_s > 0) and np.all(held.references.kmeans_wall_s > 0)
        assert np.all(np.isnan(held.references.optimizer_wall_s))  # skipped
    # hotspot layouts are clustered: far tighter nearest-neighbour distances than uniform ones
    def nearest(ue):
        d = np.linalg.norm(ue[:, None] - ue[None], axis=-1)
        d[np.diag_indices_from(d)] = np.inf
        return d.min(axis=1).mean()

    assert nearest(out["hotspots"].result.ue_xy[0]) < 0.5 * nearest(out["uniform"].result.ue_xy[0])
