"""Small runtime helpers of the plugin: the torch thread count, and reading model files with errors in one line."""

from __future__ import annotations

import contextlib
import os
from typing import Any

import torch as th

#: Environment variable that overrides the default of one torch thread.
TORCH_THREADS_ENV_VAR = "SB3_HCMIX_TORCH_THREADS"


def resolve_torch_threads(n: int | None = None) -> int:
    """The number of torch threads a training entry point should use.

    :param n: An explicit request; ``None`` reads ``SB3_HCMIX_TORCH_THREADS`` and falls back to 1.
        A value ``<= 0`` means "leave torch's own setting alone".
    :return: The resolved count (``<= 0``: leave unchanged).
    :raises ValueError: If the environment variable is not an integer.
    """
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, int):
            raise TypeError(f"torch_threads must be an int or None, got {n!r}")
        return n
    raw = os.environ.get(TORCH_THREADS_ENV_VAR, "").strip()
    if not raw:
        return 1
    try:
        return int(raw)
    except ValueError as exc:
        raise ValueError(f"{TORCH_THREADS_ENV_VAR} must be an integer, got {raw!r}") from exc


def set_torch_threads(n: int | None = 1) -> int:
    """Set torch's intra-op thread count.

    Small RL networks are dominated by per-op overhead; on few-core machines torch's default
    thread pool makes every op several times slower (docs/BENCHMARKS.md, Code choices), so the training
    entry points of this package default to one thread.

    :param n: Threads to use. ``None``: read ``SB3_HCMIX_TORCH_THREADS`` (default 1).
        ``<= 0``: leave torch's current setting unchanged.
    :return: The thread count in effect afterwards.
    """
    n = resolve_torch_threads(n)
    if n > 0 and th.get_num_threads() != n:
        th.set_num_threads(n)
    return th.get_num_threads()


def _file_name(path: Any) -> str | None:
    return os.fspath(path) if isinstance(path, (str, os.PathLike)) else None


@contextlib.contextmanager
def file_errors_in_one_line(path: Any, what: str, suffix: str):
    """Turn what SB3 raises for a missing or damaged file into one line naming it.

    SB3 appends ``suffix`` to a name it cannot find (a missing ``model.zip`` is reported as ``model.zip.zip``) and
    passes on raw ``KeyError`` / ``JSONDecodeError`` / pickle errors, or torch's ``weights_only`` error, whose advice
    (load with ``weights_only=False``) would execute whatever the file holds.

    Raises:
        FileNotFoundError: if neither ``path`` nor ``path + suffix`` exists.
        ValueError: for any error while reading (the original is not chained: it may be long and misleading).
    """
    name = _file_name(path)
    if name is not None and not os.path.exists(name) and not os.path.exists(name + suffix):
        raise FileNotFoundError(f"{what} {name!r} does not exist")
    try:
        yield
    except FileNotFoundError:
        raise
    except Exception as exc:  # zipfile, json, pickle, torch: each has its own exception types
        first = (str(exc).strip().splitlines() or [""])[0][:200]
        raise ValueError(f"{what} {name or path!r} is damaged or not a {what} ({type(exc).__name__}: {first})") from None


def read_model_file(path: Any, custom_objects: dict[str, Any] | None = None) -> tuple[dict[str, Any], set[str]]:
    """The ``data`` dict and the names of the saved torch objects of an SB3 model file, read once to check it.

    Model files are unpickled with cloudpickle: a crafted file executes code, so load only files from a trusted
    source (README). Raises as :func:`file_errors_in_one_line`.
    """
    from stable_baselines3.common.save_util import load_from_zip_file

    with file_errors_in_one_line(path, "model file", ".zip"):
        data, params, _variables = load_from_zip_file(path, device="cpu", custom_objects=custom_objects)
    if not isinstance(data, dict) or "policy_class" not in data:
        raise ValueError(f"model file {_file_name(path) or path!r} is damaged: it holds no SB3 model description")
    return data, set(params or {})
