"""The JSON forms of the evaluation protocol's results, as metrics.json and the reference files keep them."""

from __future__ import annotations

import dataclasses
from typing import Any

from sb3_hcmix.serialization import to_jsonable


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
