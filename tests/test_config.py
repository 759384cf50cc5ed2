"""AeBSConfig validation (docs/MODEL.md §8): every invalid field raises an error naming the field; dict round trip."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from env import PC_MODES, SCENARIOS, AeBSConfig
from env.config import ETA_MODES

NAN, INF = float("nan"), float("inf")

# field -> (invalid values raising ValueError, invalid values raising TypeError)
INT_MIN_1 = ([0, -1, -100], [1.5, "3", None, True, 2.0])
POSITIVE = ([0.0, -1.0, -1e-9, NAN, INF, -INF], ["1", None, True, [1.0]])
NON_NEGATIVE = ([-1.0, -1e-9, NAN, INF, -INF], ["1", None, False, [1.0]])
DB_GAIN = ([NAN, INF, -INF, 100.5, -101.0, 1e6], ["1", None, True])  # dB fields are bounded to +-100 dB
BOOL = ([], [1, 0, "yes", None, 1.0])
INVALID: dict[str, tuple[list, list]] = {
    "scenario": (["rural", "Urban", ""], [3, None, ["urban"], {"urban": 1}]),
    "n_aebs": INT_MIN_1,
    "n_ues": INT_MIN_1,
    "n_beams": INT_MIN_1,
    "max_steps": INT_MIN_1,
    "ue_seed": ([-1, -5], [0.5, "0", None, True]),
    "tx_power_mean_w": POSITIVE,
    "tx_power_std_w": NON_NEGATIVE,
    "tx_power_min_w": POSITIVE,
    "altitude_m": POSITIVE,
    "area_m": POSITIVE,
    "max_step_m": POSITIVE,
    "obs_range_m": POSITIVE,
    "ue_height_m": NON_NEGATIVE,
    "dt_s": POSITIVE,
    "min_separation_m": NON_NEGATIVE,
    "carrier_freq_hz": POSITIVE,
    "bandwidth_hz": POSITIVE,
    "pilot_ratio": ([-0.1, 1.0, 1.5, NAN, INF], ["0.1", None]),
    "noise_density_dbm_per_hz": ([NAN, INF, -INF, 1.0, -301.0, -1e300], ["1", None, True]),
    "speed_of_light_mps": POSITIVE,
    "gain_tx_dbi": DB_GAIN,
    "gain_rx_dbi": DB_GAIN,
    "noise_figure_db": ([-1.0, NAN, INF, 100.5, 1e6], ["1", None, False]),
    "blade_profile_power_w": POSITIVE,
    "induced_power_w": POSITIVE,
    "tip_speed_mps": POSITIVE,
    "mean_induced_speed_mps": POSITIVE,
    "fuselage_drag_ratio": NON_NEGATIVE,
    "air_density_kg_m3": POSITIVE,
    "rotor_solidity": POSITIVE,
    "rotor_disc_area_m2": POSITIVE,
    "pc_mode": (["per_user", ""], [None, ["per_ue"]]),
    "eta_mode": (["fixed"], [None, ["corrected"]]),
    "idle_aebs_transmit": BOOL,
    "resample_ues": BOOL,
    "ue_distribution": (["gaussian", "Uniform", ""], [None, 1, ["uniform"]]),
    "n_hotspots": ([0, -1, 1001], [1.5, "3", None, True]),
    "hotspot_spread_m": POSITIVE,
    "hotspot_fraction": ([-0.1, 1.01, NAN, INF], ["0.5", None, True]),
    "collision_penalty": NON_NEGATIVE,
    "boundary_penalty": NON_NEGATIVE,
    "objective": (["EE", "qos", ""], [None, 1, ["ee"]]),
    "agent_reward": (["difference ", "individual", ""], [None, 1, ["shared"]]),
    "site_hint": (["kmeans", "optimizer", ""], [None, 1, ["none"]]),
    # "hint" measures against the hinted sites, and the default config has no site hint
    "reward_baseline": (["kmeans", "", "hint"], [None, 1, ["none"]]),
    # 25 m is a residual around a hinted move, and the default config has no site hint
    "hint_residual_m": ([-1.0, NAN, INF, 25.0], ["1", None, False, [1.0]]),
    # snapping moves a residual's target: the default config has none
    "hint_snap_to_ue": ([True], BOOL[1]),
    # 50 restarts are the hint's, and the default config has no site hint
    "hint_restarts": ([0, -1, 50], [1.5, "10", None, True]),
    "min_rate_bps": NON_NEGATIVE,
    "qos_penalty_mbit_per_j": NON_NEGATIVE,
    "obs_visibility_bits": BOOL,
    "obs_mode": (["global", "Paper", ""], [None, 1, ["local"]]),
    "sensing_range_m": POSITIVE,
    "sensing_sectors": ([0, -1, 65], [1.5, "8", None, True]),
    "sensing_rings": ([0, -2, 17], [2.0, "3", None, False]),
}
CASES = [(f, v, ValueError) for f, (bad, _) in INVALID.items() for v in bad] + [
    (f, v, TypeError) for f, (_, bad) in INVALID.items() for v in bad
]


def test_every_field_has_invalid_cases():
    """A new field must come with its invalid values here."""
    names = {f.name for f in dataclasses.fields(AeBSConfig)}
    assert names == set(INVALID), (sorted(names - set(INVALID)), sorted(set(INVALID) - names))


def test_defaults_are_the_spec_values():
    cfg = AeBSConfig()
    assert (cfg.scenario, cfg.n_aebs, cfg.n_ues, cfg.n_beams) == ("urban", 10, 100, 4)
    assert (cfg.tx_power_mean_w, cfg.tx_power_std_w, cfg.altitude_m, cfg.area_m) == (20.0, 2.0, 20.0, 2000.0)
    assert (cfg.max_step_m, cfg.obs_range_m, cfg.dt_s, cfg.max_steps) == (100.0, 200.0, 1.0, 50)
    assert (cfg.min_separation_m, cfg.gain_tx_dbi, cfg.gain_rx_dbi, cfg.noise_figure_db) == (10.0, 0.0, 0.0, 0.0)
    assert (cfg.carrier_freq_hz, cfg.bandwidth_hz, cfg.pilot_ratio) == (30e9, 150e6, 2e-4)
    assert (cfg.blade_profile_power_w, cfg.induced_power_w, cfg.tip_speed_mps) == (112.203, 10.574, 60.0)
    assert (cfg.mean_induced_speed_mps, cfg.fuselage_drag_ratio, cfg.air_density_kg_m3) == (2.486, 0.5, 1.225)
    assert (cfg.rotor_solidity, cfg.rotor_disc_area_m2) == (0.0832, 0.2827)
    assert (cfg.pc_mode, cfg.eta_mode, cfg.idle_aebs_transmit, cfg.resample_ues) == ("per_ue", "corrected", True, False)
    assert (cfg.ue_seed, cfg.collision_penalty) == (0, 1.0)
    assert cfg.los_params == SCENARIOS["urban"] == (9.61, 0.16, 1.0, 20.0)
    assert (cfg.obs_mode, cfg.sensing_range_m, cfg.sensing_sectors, cfg.sensing_rings) == ("local", 1000.0, 8, 3)
    assert cfg.agent_obs_dim == 2 + 24 + 2 + 27 and cfg.state_dim == 40 + 100
    paper = cfg.replace(obs_mode="paper")  # docs/MODEL.md §6
    assert paper.agent_obs_dim == 20 and paper.state_dim == 40


@pytest.mark.parametrize(("field", "value", "error"), CASES, ids=[f"{f}={v!r}" for f, v, _ in CASES])
def test_invalid_field_raises_naming_the_field(field, value, error):
    with pytest.raises(error) as excinfo:
        AeBSConfig(**{field: value})
    assert field in str(excinfo.value)
    if error is ValueError and not (isinstance(value, float) and math.isnan(value)):
        assert repr(value) in str(excinfo.value)  # the message also shows the value


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"ue_height_m": 20.0}, "ue_height_m"),  # UEs must sit below the AeBSs
        ({"ue_height_m": 25.0, "altitude_m": 20.0}, "ue_height_m"),
        ({"min_separation_m": 2000.0}, "min_separation_m"),
        ({"n_aebs": 200, "min_separation_m": 150.0}, "n_aebs"),  # cannot pack 200 discs of 150 m
    ],
)
def test_cross_field_constraints(changes, field):
    with pytest.raises(ValueError, match=field):
        AeBSConfig(**changes)


def test_valid_edge_values_are_accepted():
    AeBSConfig(n_aebs=1, n_ues=1, n_beams=1, max_steps=1, tx_power_std_w=0.0, min_separation_m=0.0)
    AeBSConfig(pilot_ratio=0.0, fuselage_drag_ratio=0.0, collision_penalty=0.0, ue_height_m=1.5)
    AeBSConfig(tx_power_mean_w=20, area_m=1000)  # ints for float fields
    for scenario in SCENARIOS:
        assert AeBSConfig(scenario=scenario).los_params == SCENARIOS[scenario]
    for mode in PC_MODES:
        AeBSConfig(pc_mode=mode)
    for mode in ETA_MODES:
        AeBSConfig(eta_mode=mode)


def test_frozen_and_hashable():
    cfg = AeBSConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_aebs = 3  # type: ignore[misc]
    assert hash(cfg) == hash(AeBSConfig())
    assert cfg == AeBSConfig() and cfg != AeBSConfig(n_aebs=3)


def test_replace_validates():
    cfg = AeBSConfig().replace(n_aebs=3, scenario="suburban")
    assert (cfg.n_aebs, cfg.scenario) == (3, "suburban")
    with pytest.raises(ValueError, match="n_aebs"):
        AeBSConfig().replace(n_aebs=0)


def test_derived_dimensions():
    assert AeBSConfig(n_aebs=3, obs_visibility_bits=True, obs_mode="paper").agent_obs_dim == 6 + 2
    assert AeBSConfig(n_aebs=3, resample_ues=True, obs_mode="paper").state_dim == 12 + 100
    assert AeBSConfig(n_aebs=3, resample_ues=True).state_dim == 12 + 100  # local: the histogram either way


def test_to_dict_from_dict_round_trip():
    cfg = AeBSConfig(scenario="highrise_urban", n_aebs=4, n_ues=37, gain_tx_dbi=3.5, resample_ues=True, ue_seed=9)
    data = cfg.to_dict()
    assert set(data) == {f.name for f in dataclasses.fields(AeBSConfig)}
    assert AeBSConfig.from_dict(data) == cfg
    assert AeBSConfig.from_dict(json.loads(json.dumps(data))) == cfg  # JSON-serialisable
    assert AeBSConfig.from_dict({}) == AeBSConfig()
    assert AeBSConfig.from_dict({"n_aebs": 5}) == AeBSConfig(n_aebs=5)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="n_drones"):
        AeBSConfig.from_dict({"n_drones": 3})
    with pytest.raises(ValueError, match="n_aebs"):
        AeBSConfig.from_dict({"n_aebs": 0})


# ---------------------------------------------------------------------------------------------- hypothesis
def _invalid_value(field: str):
    bad_value, bad_type = INVALID[field]
    kind = INVALID[field]
    strategies = [st.sampled_from(bad_value + bad_type)]
    if kind is POSITIVE:
        strategies.append(st.floats(max_value=0.0, allow_nan=False))
    if kind is NON_NEGATIVE:
        strategies.append(st.floats(max_value=0.0, exclude_max=True, allow_nan=False))
    if kind is INT_MIN_1:
        strategies.append(st.integers(max_value=0))
    if kind is DB_GAIN:
        strategies.append(st.floats(min_value=100.0, exclude_min=True) | st.floats(max_value=-100.0, exclude_max=True))
    if kind is BOOL:
        strategies.append(st.integers() | st.text(max_size=3))
    return st.one_of(strategies)


@st.composite
def field_and_invalid_value(draw):
    field = draw(st.sampled_from(sorted(INVALID)))
    return field, draw(_invalid_value(field))


@settings(max_examples=200, deadline=None)
@given(field_and_invalid_value())
def test_hypothesis_invalid_values_raise_naming_the_field(case):
    field, value = case
    with pytest.raises((ValueError, TypeError)) as excinfo:
        AeBSConfig(**{field: value})
    assert field in str(excinfo.value)


@settings(max_examples=100, deadline=None)
@given(
    n_aebs=st.integers(1, 30),
    n_ues=st.integers(1, 500),
    tx=st.floats(0.01, 1e3),
    std=st.floats(0.0, 10.0),
    scenario=st.sampled_from(sorted(SCENARIOS)),
    seed=st.integers(0, 2**32),
)
def test_hypothesis_valid_values_round_trip(n_aebs, n_ues, tx, std, scenario, seed):
    cfg = AeBSConfig(n_aebs=n_aebs, n_ues=n_ues, tx_power_mean_w=tx, tx_power_std_w=std, scenario=scenario, ue_seed=seed)
    assert AeBSConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


# ============================================================================================== bounds (issue 12)
from env.config import BOUNDS, MAX_AEBS_X_UES, OBS_MODES  # noqa: E402

_DEFAULTS = AeBSConfig()
_FLOAT_BOUNDED = sorted(n for n in BOUNDS if isinstance(getattr(_DEFAULTS, n), float))
#: Small sizes so that a sampled config steps in milliseconds; the size bounds have their own test.
_SMALL = {"n_aebs": 3, "n_ues": 20, "max_steps": 4}


def test_issue_12_overflowing_values_are_refused_naming_the_field():
    for field, value in (("altitude_m", 1e308), ("tx_power_mean_w", 1e-320), ("boundary_penalty", 1e308),
                         ("area_m", 10**30), ("n_ues", 10**9), ("area_m", 10**400)):
        with pytest.raises(ValueError, match=field):
            AeBSConfig(**{field: value})


def test_ints_in_float_fields_become_floats():
    cfg = AeBSConfig(area_m=3000, tx_power_mean_w=20)
    assert type(cfg.area_m) is float and type(cfg.tx_power_mean_w) is float
    assert cfg == AeBSConfig(area_m=3000.0, tx_power_mean_w=20.0)


def test_size_bounds():
    with pytest.raises(ValueError, match="n_aebs \\* n_ues"):
        AeBSConfig(n_aebs=1_000, n_ues=MAX_AEBS_X_UES // 1_000 + 1)
    for field in ("n_aebs", "n_ues", "n_beams", "max_steps"):
        high = BOUNDS[field][1]
        AeBSConfig(**{field: high, **({"n_ues": 100} if field == "n_aebs" else {})})
        with pytest.raises(ValueError, match=field):
            AeBSConfig(**{field: high + 1})


def _beyond(field: str) -> st.SearchStrategy:
    low, high = BOUNDS[field]
    above = st.floats(high, 1.7e308, exclude_min=True) | st.sampled_from([high * (1 + 1e-9), 1e308])
    if low is None:
        return above
    return above | st.floats(0.0, low, exclude_min=True, exclude_max=True) | st.just(low * (1 - 1e-9))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_FLOAT_BOUNDED).flatmap(lambda f: st.tuples(st.just(f), _beyond(f))))
def test_hypothesis_values_beyond_the_bounds_are_refused(case):
    field, value = case
    with pytest.raises(ValueError, match=field):
        AeBSConfig(**{**_SMALL, field: value})


def _within(field: str) -> st.SearchStrategy:
    low, high = BOUNDS[field]
    default = getattr(_DEFAULTS, field)
    edge = [high] + ([low] if low is not None else [0.0] if default == 0.0 else [])
    return st.sampled_from(edge) | st.just(default)


def _assert_steps_finite(cfg: AeBSConfig) -> None:
    """Reset and steps at full speed: finite observations, rewards and info, no overflow or invalid warnings."""
    import warnings

    import numpy as np

    from env import MultiAeBSJointEnv

    env = MultiAeBSJointEnv(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        obs, info = env.reset(seed=0)
        assert np.all(np.isfinite(obs))
        for k in range(4):
            action = np.full(env.action_space.shape, 1.0 if k % 2 else -1.0, dtype=np.float32)
            obs, reward, _term, _trunc, info = env.step(action)
            assert np.all(np.isfinite(obs)) and math.isfinite(reward), (k, obs, reward)
            for key, value in info.items():
                if isinstance(value, (float, np.floating)):
                    assert math.isfinite(value), (key, value)


_EDGES = [(f, v) for f in _FLOAT_BOUNDED for v in BOUNDS[f] if v is not None]


@pytest.mark.parametrize(("field", "value"), _EDGES, ids=[f"{f}={v:g}" for f, v in _EDGES])
def test_each_field_at_its_bound_keeps_every_step_finite(field, value):
    # the lowest altitude / area need the UEs on the ground and AeBSs that fit
    overrides = {"altitude_m": {"ue_height_m": 0.0}, "area_m": {"min_separation_m": 0.1}}.get(field, {})
    _assert_steps_finite(AeBSConfig(**{**_SMALL, **overrides, field: value}))


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from(_FLOAT_BOUNDED), st.none(), min_size=2, max_size=8).flatmap(
    lambda d: st.fixed_dictionaries({f: _within(f) for f in d})), st.sampled_from(OBS_MODES))
def test_hypothesis_values_at_the_bounds_keep_every_step_finite(overrides, obs_mode):
    """Several fields at their bounds at once (the extremes combine: longest path, largest power, fastest flight)."""
    from hypothesis import assume

    try:
        cfg = AeBSConfig(**{**_SMALL, **overrides, "obs_mode": obs_mode})
    except ValueError:
        assume(False)  # a cross-field rule (ue_height_m < altitude_m, packing density, ...)
    _assert_steps_finite(cfg)
