"""JSON helpers shared by every layer above the plugin core: one sanitizer, one canonical form, one content hash."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

#: ``json.dumps``'s own separators: the study names of ``tuning`` hash with these (names of existing studies must not
#: change); everything else hashes the compact form.
DEFAULT_SEPARATORS = (", ", ": ")
COMPACT_SEPARATORS = (",", ":")


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays to Python, tuples to lists, keys to strings, and NaN / inf to
    ``None`` (strict JSON has neither; readers take ``None`` for NaN)."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else None
    return obj


def canonical_json(obj: Any, separators: tuple[str, str] = COMPACT_SEPARATORS) -> str:
    """Deterministic JSON (sorted keys; compact unless told): the input of every content hash."""
    return json.dumps(obj, sort_keys=True, separators=separators, default=repr)


def content_hash(obj: Any, n: int = 8, separators: tuple[str, str] = COMPACT_SEPARATORS) -> str:
    """First ``n`` hex digits of the SHA-256 of :func:`canonical_json` ``(obj, separators)``."""
    return hashlib.sha256(canonical_json(obj, separators).encode()).hexdigest()[:n]
