"""A reference job: the random, k-means and optimized layouts (and the heuristic flights) of one setting on its
evaluation episodes (docs/MODEL.md §5/§9), one JSON file ``<root>/references/<setting>/<hash>.json`` -- the on-disk
cache of the slow optimizer."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from experiments.rundir import cleanup_stale_tmp, is_done, load_result, references_payload, write_json_atomic
from experiments.specs import ReferenceSpec


def execute_reference(spec: ReferenceSpec, path: str | os.PathLike[str], *,
                      progress: bool | None = False) -> dict[str, Any]:
    """Compute the reference layouts of ``spec`` and write them to ``path`` atomically (skipped if present).

    Episodes are computed one at a time so that a progress bar can follow the slow optimizer.
    """
    from env.evaluation import reference_scores

    path = Path(path)
    if is_done(path):
        data = load_result(path)
        data["skipped"] = True
        return data
    path.parent.mkdir(parents=True, exist_ok=True)
    cleanup_stale_tmp(path.parent)
    t0 = time.perf_counter()
    cfg = spec.aebs_config()
    seeds = range(spec.eval.seed, spec.eval.seed + spec.eval.n_episodes)
    if progress is not False:
        from tqdm.auto import tqdm

        seeds = tqdm(seeds, desc="references", unit="episode", leave=False, disable=None if progress is None else False)
    parts = [
        references_payload(reference_scores(
            cfg, seed=s, n_episodes=1,
            n_random_layouts=spec.references.n_random_layouts,
            optimizer_starts=spec.references.optimizer_starts,
            optimizer_time_limit_s=spec.references.optimizer_time_limit_s,
        ))
        for s in seeds
    ]
    data = {k: (sum((p[k] for p in parts), []) if isinstance(parts[0][k], list) else parts[0][k]) for k in parts[0]}
    data.update(key=spec.key, setting=spec.setting, spec=spec.to_dict(), wall_s=time.perf_counter() - t0)
    write_json_atomic(path, data)
    return data


def optimizer_safety_net_note(reference_results: Iterable[Mapping[str, Any]]) -> str | None:
    """A warning if the optimizer's wall-clock safety net stopped it in any episode of these reference results
    (its EE then depends on machine load, not only on the seed); ``None`` if it never did."""
    hit = total = 0
    for data in reference_results:
        flags = data.get("optimizer_timed_out") or []
        hit += sum(bool(f) for f in flags)
        total += len(flags)
    if not hit:
        return None
    return (f"warning: the optimizer's wall-clock safety net stopped it in {hit} of {total} episode(s): those "
            "optimized EEs depend on machine load; rerun on a quieter machine or with a longer time limit")
