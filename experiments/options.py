"""What the two command lines (``sb3-hcmix`` and ``sb3-hcmix tune``) share besides argparse types: the one table
of the AeBSConfig fields that get their own option, how they are added, and the one ``KEY=VALUE`` parser
(``--params``, ``--env-set``, ``tune --set``); and the install hint of a missing optional package.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from env import SCENARIOS, AeBSConfig
from env.config import ETA_MODES, OBJECTIVES, OBS_MODES, PC_MODES, UE_DISTRIBUTIONS
from experiments.argtypes import integer, real

#: AeBSConfig fields with their own option: (field, type, help). Any other field: ``--env-set FIELD=VALUE``.
CONFIG_OPTIONS: tuple[tuple[str, type, str], ...] = (
    ("scenario", str, f"channel scenario, Table 3 ({', '.join(SCENARIOS)})"),
    ("n_aebs", int, "number of AeBSs M (Fig. 4 sweeps 8-14)"),
    ("n_ues", int, "number of UEs (Fig. 3)"),
    ("n_beams", int, "mmWave beams per AeBS N_b (Fig. 6)"),
    ("tx_power_mean_w", float, "mean transmit power per AeBS, W (Fig. 7)"),
    ("tx_power_std_w", float, "standard deviation of the transmit power, W"),
    ("max_steps", int, "steps per episode"),
    ("ue_seed", int, "seed of the (fixed) UE layout"),
    ("resample_ues", bool, "draw a new UE layout every episode"),
    ("ue_distribution", str, f"how UE layouts are drawn ({', '.join(UE_DISTRIBUTIONS)}; hotspot fields: --env-set)"),
    ("dt_s", float, "duration of one step, s"),
    ("max_step_m", float, "largest move per axis and step, m"),
    ("min_separation_m", float, "minimum AeBS separation (C4), m"),
    ("obs_range_m", float, "observation range, m"),
    ("obs_mode", str, f"what an AeBS observes ({', '.join(OBS_MODES)}): the paper's positions, or local sensing"),
    ("sensing_range_m", float, "local mode: UEs within this distance are counted, m"),
    ("altitude_m", float, "AeBS altitude, m"),
    ("gain_tx_dbi", float, "transmit antenna gain, dBi"),
    ("gain_rx_dbi", float, "receive antenna gain, dBi"),
    ("noise_figure_db", float, "receiver noise figure, dB"),
    ("pc_mode", str, f"communication-power reading of Eq. (10) ({', '.join(PC_MODES)})"),
    ("eta_mode", str, f"resource share of Eq. (7) ({', '.join(ETA_MODES)})"),
    ("collision_penalty", float, "reward penalty per attempted colliding pair"),
    ("boundary_penalty", float, "reward penalty per 100 m clipped at the area boundary"),
    ("objective", str, f"what the reward and the references maximise ({', '.join(OBJECTIVES)}; docs/MODEL.md §10)"),
    ("min_rate_bps", float, "per-UE minimum rate, bit/s: coverage counts the UEs at or above it; ee_qos enforces it"),
    ("qos_penalty_mbit_per_j", float, "ee_qos: Mbit/J taken off per unit of mean relative rate shortfall"),
)


def config_flag(field: str) -> str:
    """The option of an AeBSConfig field: ``n_aebs`` -> ``--n-aebs``."""
    return "--" + field.replace("_", "-")


def add_config_options(group: Any, dest_prefix: str = "") -> None:
    """One option per :data:`CONFIG_OPTIONS` field on ``group`` (a parser or argument group), stored as
    ``<dest_prefix><field>`` (``None`` when not given; AeBSConfig validates the value). An option the parser already
    has is left alone (``sb3-hcmix tune`` shares its parser's options)."""
    defaults = AeBSConfig()
    for field, kind, text in CONFIG_OPTIONS:
        flag = config_flag(field)
        if flag in group._option_string_actions:
            continue
        help_text = f"{text} (default {getattr(defaults, field)})"
        if kind is bool:
            group.add_argument(flag, dest=dest_prefix + field, action=argparse.BooleanOptionalAction, default=None,
                               help=help_text)
        else:
            parse = {int: integer, float: real, str: str}[kind]
            group.add_argument(flag, dest=dest_prefix + field, type=parse, default=None,
                               metavar=kind.__name__.upper(), help=help_text)


def parse_assignments(items: Sequence[str] | None) -> dict[str, Any]:
    """``["learning_rate=1e-3", "net_arch=[64,64]"]`` -> a dict; values are JSON (bare words stay strings).

    ``KEY:VALUE`` (rl-baselines3-zoo's ``-params`` syntax) is accepted for items without ``=``.

    Raises:
        ValueError: for an item without ``=`` / ``:`` or with an empty key.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        if "=" not in item and ":" not in item:
            raise ValueError(f"expected KEY=VALUE (or rl-baselines3-zoo's KEY:VALUE), got {item!r}")
        key, raw = item.split("=" if "=" in item else ":", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"expected KEY=VALUE with a non-empty KEY, got {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            lowered = raw.strip().lower()
            value = {"true": True, "false": False, "none": None, "null": None}.get(lowered, raw.strip())
        if value in ("True", "False"):
            value = value == "True"
        out[key] = value
    return out


#: Optional packages -> the extra of ``sb3-hcmix`` that installs them (the core needs none of them).
OPTIONAL_EXTRAS: dict[str, str] = {
    "matplotlib": "experiments",
    "rich": "experiments",
    "tqdm": "experiments",
    "optuna": "tune",
    "psycopg": "postgres",
    "mpe2": "mpe",
    "ray": "cluster",
}


def missing_extra_message(exc: BaseException) -> str | None:
    """A one-line install hint when ``exc`` is the ModuleNotFoundError of an optional package, else ``None``.

    :param exc: The exception raised by an import.
    :return: e.g. ``"needs the optional package 'matplotlib': pip install 'sb3-hcmix[experiments]'"``.
    """
    if not isinstance(exc, ModuleNotFoundError):
        return None
    root = (exc.name or "").split(".")[0]
    extra = OPTIONAL_EXTRAS.get(root)
    if extra is None:
        return None
    return f"needs the optional package {root!r}, which is not installed: pip install 'sb3-hcmix[{extra}]'"
