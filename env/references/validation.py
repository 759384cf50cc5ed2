"""Input checks shared by the references (each names the parameter, the value and what is allowed)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from env.config import AeBSConfig

#: What the ``rng`` arguments accept: anything ``np.random.default_rng`` takes (Generator, int, [int, ...], None).
RngLike = np.random.Generator | np.random.SeedSequence | int | Sequence[int] | None


def _check_config(config: object) -> AeBSConfig:
    if not isinstance(config, AeBSConfig):
        raise TypeError(f"config must be an AeBSConfig, got {type(config).__name__}")
    return config


def _as_rng(rng: RngLike) -> np.random.Generator:
    """A Generator passes through; a seed (int, sequence of ints, SeedSequence) or None makes a fresh one."""
    if isinstance(rng, (bool, str, bytes, float)):
        raise TypeError(f"rng must be a numpy Generator, a seed or None, got {type(rng).__name__}")
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"rng must be a numpy Generator, a seed or None, got {rng!r}") from exc


def _check_points(name: str, value: object, n_rows: int | None = None) -> np.ndarray:
    """(N, 2) finite float array (N == n_rows if given)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1 or (n_rows is not None and arr.shape[0] != n_rows):
        want = f"({n_rows}, 2)" if n_rows is not None else "(N, 2) with N >= 1"
        raise ValueError(f"{name} must have shape {want}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr


def _check_tx(value: object, config: AeBSConfig) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (config.n_aebs,):
        raise ValueError(f"tx_power_w must have shape ({config.n_aebs},) (config.n_aebs), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError("tx_power_w must be finite and >= 0 W")
    return arr


def _check_positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return int(value)
