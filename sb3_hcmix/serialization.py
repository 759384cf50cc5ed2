"""File helpers shared by every layer above the plugin core: one JSON sanitizer, one canonical form, one content
hash, and the one atomic write (:func:`atomic_path`) of everything the commands publish."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import socket
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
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


#: The name of a temp file or directory of this package: ``.<final name>.tmp-<host>-<pid>[-<hex>][.<suffix>]``. The
#: host and pid say whose it is: a dead writer's leftovers of this host can be removed, and they never make a folder
#: look foreign (``experiments.rundir``).
TEMP_NAME_RE = re.compile(
    r"^\.(?P<name>.+)\.tmp-(?P<host>[A-Za-z0-9_.-]+?)-(?P<pid>\d+)(?:-[0-9a-f]+)?(?:\.[A-Za-z0-9]+)?$")


def host_name() -> str:
    """This machine's name, reduced to characters that are safe in file names."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "host"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; leaving the block without an error publishes it as ``path``.

    The temporary file (same directory, named by :data:`TEMP_NAME_RE`, ending in ``path``'s suffix so that writers
    that read the format off the name still work) is fsynced and renamed over ``path`` in one ``os.replace``: readers
    see the old file or the complete new one, never a truncated file (POSIX rename semantics). On an error or an
    interrupt it is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{host_name()}-{os.getpid()}-{uuid.uuid4().hex[:6]}{path.suffix}")
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
