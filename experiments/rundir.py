"""The on-disk contract of runs and sweep outputs: atomic files, temp names, ownership markers, finished or not.

- A run directory is built in a hidden sibling ``.<name>.tmp-<host>-<pid>`` and moved into place with one
  ``os.replace`` (:func:`publish_run`) once ``done.json`` is in it: the final directory either does not exist or is
  complete. **A run is finished iff its directory holds a valid done.json** (:func:`is_done`); a reference job is one
  JSON file, finished once it parses.
- Temp names carry the host and pid of their writer: :func:`cleanup_stale_tmp` removes only those of dead processes
  of this host (another machine's in-progress run on a shared filesystem is left alone).
- **Only a directory that holds** :data:`RUN_MARKER` **(or is empty) is ever replaced** (:func:`check_replaceable_run`);
  a sweep writes only into an output directory that holds :data:`OUTPUT_MARKER`, is empty, or holds nothing but what a
  sweep writes (:func:`claim_output_dir`). Nothing a user owns is deleted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

from sb3_hcmix.serialization import TEMP_NAME_RE, atomic_path, host_name, to_jsonable
from tuning.processes import pid_alive

#: Marker file that defines "this run is finished".
DONE_FILE = "done.json"
#: Written first into every run directory: a directory is only ever replaced if it holds this (or is empty).
RUN_MARKER = ".sb3-hcmix-run"
#: Written first into the output directory of a sweep (``compare``, ``reproduce``): files are only written into
#: an existing directory that holds it, is empty, or holds nothing but what a sweep writes.
OUTPUT_MARKER = ".sb3-hcmix-output"
#: Every name a run directory of ours holds (``evaluate`` adds evaluation.json and, outside a sweep, references/).
_RUN_ENTRIES = frozenset({RUN_MARKER, "spec.json", "config.json", "hyperparams.json", "model.zip", "model.tmp.zip",
                          "metrics.json", DONE_FILE, "evaluation.json", "references", "checkpoints"})
#: Subdirectory of a run with the ``train --checkpoint-every`` models and replay buffers.
CHECKPOINT_DIR = "checkpoints"


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically (:func:`sb3_hcmix.serialization.atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(to_jsonable(data), fh, indent=1, allow_nan=False)


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file (``None`` values stand for NaN, see :func:`sb3_hcmix.serialization.to_jsonable`)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.tmp-{host_name()}-{os.getpid()}")


def cleanup_stale_tmp(directory: str | os.PathLike[str]) -> int:
    """Remove temp files / directories left in ``directory`` by dead processes *of this host*; return how many.

    Temp names carry the host and pid of their writer; on another host a pid says nothing, so only this host's
    leftovers are removed (another machine's in-progress run on a shared filesystem is left alone).
    """
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    host, removed = host_name(), 0
    for entry in directory.iterdir():
        m = TEMP_NAME_RE.match(entry.name)
        if not m or m["host"] != host or pid_alive(int(m["pid"])):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
        removed += 1
    return removed


# ============================================================================================== ownership
def _is_our_tmp(name: str) -> bool:
    return TEMP_NAME_RE.match(name) is not None


def _foreign_run_entries(path: Path) -> list[str]:
    return sorted(e.name for e in path.iterdir() if e.name not in _RUN_ENTRIES and not _is_our_tmp(e.name))


def check_replaceable_run(path: str | os.PathLike[str]) -> None:
    """Refuse (``FileExistsError``) to replace ``path`` unless it is absent, empty, or a run directory of ours.

    Ours: it holds :data:`RUN_MARKER` (or, written by an older version, a ``spec.json`` of kind ``train``) and
    nothing but the files a run writes. A user's folder given as ``--out`` by mistake is thus never deleted.
    """
    path = Path(os.path.abspath(path))
    here = Path.cwd().resolve()
    if path == here or path in here.parents:
        raise FileExistsError(f"run directory {str(path)!r} is the current directory or one of its parents; "
                              "choose a new directory, e.g. runs/<name>")
    if not os.path.lexists(path):
        return
    if path.is_symlink() or not path.is_dir():
        raise FileExistsError(f"run directory {str(path)!r} exists and is not a directory; it is left untouched, "
                              "choose another output path")
    entries = [e.name for e in path.iterdir()]
    if not entries:
        return
    ours = (path / RUN_MARKER).is_file()
    if not ours:
        with contextlib.suppress(OSError, ValueError):
            spec = read_json(path / "spec.json")
            ours = isinstance(spec, dict) and spec.get("kind") == "train"
    foreign = _foreign_run_entries(path)
    if not ours or foreign:
        what = f"holds files that are not part of a run ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''})" \
            if foreign else "is not a run directory of sb3-hcmix"
        raise FileExistsError(f"{str(path)!r} {what}; it is left untouched: choose another output directory "
                              "(or move those files away)")


_OUTPUT_ENTRY_RE = re.compile(r"^(runs|references|queue\.journal|run_info\.json|compare\.(csv|json)|"
                              r"learning_curves\.png|deployment_ee\.png|deployment_maps\.png|"
                              r"fig\d+(_deployment|_episode)?\.(png|csv|json))$")


def claim_output_dir(path: str | os.PathLike[str]) -> Path:
    """Create (or adopt) the output directory of a sweep; write :data:`OUTPUT_MARKER` first; return it.

    An existing directory is used only if it holds the marker, is empty, or holds nothing but what a sweep writes
    (outputs of an older version); anything else raises ``FileExistsError`` and is left untouched, so a sweep never
    overwrites a user's ``compare.csv`` or ``runs/`` folder.
    """
    path = Path(path)
    if os.path.lexists(path):
        if not path.is_dir():
            raise FileExistsError(f"output directory {str(path)!r} exists and is not a directory; choose another --out")
        if not (path / OUTPUT_MARKER).is_file():
            foreign = sorted(e.name for e in path.iterdir()
                             if not _OUTPUT_ENTRY_RE.match(e.name) and not _is_our_tmp(e.name))
            if foreign:
                raise FileExistsError(
                    f"output directory {str(path)!r} is not an sb3-hcmix output (it holds "
                    f"{', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}); it is left untouched: choose "
                    "another --out")
    path.mkdir(parents=True, exist_ok=True)
    if not (path / OUTPUT_MARKER).is_file():
        write_json_atomic(path / OUTPUT_MARKER, {"written_by": "sb3-hcmix", "created_unix": time.time()})
    return path


# ============================================================================================== done / load
def is_done(path: str | os.PathLike[str]) -> bool:
    """Whether the run directory (or reference file) at ``path`` is finished and readable."""
    path = Path(path)
    try:
        if path.suffix == ".json":
            read_json(path)
            return True
        marker = read_json(path / DONE_FILE)
        return isinstance(marker, dict) and (path / "metrics.json").is_file()
    except (OSError, ValueError):
        return False


def load_result(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The metrics of a finished train run directory, or the content of a reference file."""
    path = Path(path)
    return read_json(path if path.suffix == ".json" else path / "metrics.json")



def publish_run(tmp: Path, final: Path, replace_done: bool = False) -> None:
    """Move the complete ``tmp`` directory to ``final`` (one rename), replacing an unfinished ``final``.

    If another worker finished the same run meanwhile (a finished ``final`` appeared), its result is kept and ours
    dropped: both are complete, and keeping the first avoids ever deleting a finished run -- unless
    ``replace_done`` (``train --force``) asks for the new one. Only a run directory of ours is ever replaced
    (:func:`check_replaceable_run`).
    """
    for _ in range(3):
        if is_done(final) and not replace_done:
            return
        if os.path.lexists(final):
            check_replaceable_run(final)
            # unfinished leftover: move it aside first (rename is atomic; rmtree of the aside copy is not)
            aside = final.with_name(f".{final.name}.stale-{host_name()}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
            with contextlib.suppress(FileNotFoundError):
                os.replace(final, aside)
            shutil.rmtree(aside, ignore_errors=True)
        try:
            os.replace(tmp, final)
            return
        except OSError:
            continue  # someone else published (or left something) in between: look again
    raise OSError(f"could not move the finished run {tmp} to {final}")


# ============================================================================================== what the files hold
def evaluation_payload(result: Any) -> dict[str, Any]:
    """The JSON part of an :class:`~env.evaluation.EvaluationResult` kept in metrics.json.

    The UE positions are dropped: they follow from ``config.ue_seed`` (and would dominate the file's size).
    """
    data = result.to_dict()
    data.pop("ue_xy", None)
    data.pop("config", None)
    return data


def references_payload(refs: Any) -> dict[str, Any]:
    """JSON form of a :class:`~env.evaluation.ReferenceScores` (per-episode fields are lists; the ``per_user``
    entries become top-level ``<reference>_<metric>`` lists, so that episodes concatenate like the others)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(refs):
        if f.name in ("config", "per_user"):
            continue
        out[f.name] = to_jsonable(getattr(refs, f.name))
    out.update({name: to_jsonable(values) for name, values in refs.per_user.items()})
    return out
