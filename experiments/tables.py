"""Aggregate finished runs into tables: mean and 95 % confidence interval per algorithm (and setting).

Statistics (docs/MODEL.md §9): each training seed is evaluated on the same ``n_episodes`` deterministic episodes; a seed's
value is the mean over its episodes, and the table reports the mean over seeds with a Student-t 95 % interval
(n - 1 degrees of freedom). With a single seed the interval is taken over that seed's episodes instead (column
``ci_over``), which ignores seed-to-seed variation -- use >= 5 seeds for conclusions.

Fraction of optimized and normalised score are computed per episode against the references of the *same* episode
(same UE layout and transmit powers), then averaged like the other metrics.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from env.evaluation import fraction_of_optimized, mean_confidence_interval, normalized_score
from experiments.algorithms import display_name
from experiments.rundir import write_json_atomic
from experiments.specs import ReferenceSpec, TrainSpec, describe_config
from sb3_hcmix.serialization import atomic_path

#: (column, metrics.json evaluation key or derived name, header, format) of the per-algorithm metrics.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("deployment_ee", "Deployment EE (Mbit/J)", "{:.3f}"),
    ("objective", "Objective (Mbit/J)", "{:.3f}"),
    ("coverage", "Coverage", "{:.1%}"),
    ("jain_index", "Jain's index", "{:.2f}"),
    ("median_rate", "Median rate (Mbit/s)", "{:.1f}"),
    ("p5_rate", "5th pct rate (Mbit/s)", "{:.1f}"),
    ("episode_ee", "Episode EE (Mbit/J)", "{:.3f}"),
    ("capacity", "Capacity (Mbit/s)", "{:,.0f}"),
    ("energy", "Energy (J/step)", "{:,.0f}"),
    ("final_capacity", "Final capacity (Mbit/s)", "{:,.0f}"),
    ("final_energy", "Final energy (J/step)", "{:,.0f}"),
    ("fraction_of_optimized", "Fraction of optimized", "{:.1%}"),
    ("fraction_of_optimized_objective", "Fraction of optimized objective", "{:.1%}"),
    ("normalized_score", "Normalised score", "{:.2f}"),
    ("train_wall_s", "Train time (s)", "{:.0f}"),
    ("train_cpu_s", "Train CPU time (s)", "{:.0f}"),
)
#: When a run's learning curve first reaches k-means' deployment EE on the curve's episodes: (row key, header, format),
#: the mean over the seeds that reach it (``kmeans_reached`` of ``n_seeds``). The times are training wall and CPU
#: seconds without the curve's own evaluations; curves recorded before the points carried times have NaN there.
REACH_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("steps_to_kmeans", "Steps to k-means", "{:,.0f}"),
    ("train_wall_s_to_kmeans", "Train time to k-means (s)", "{:.0f}"),
    ("train_cpu_s_to_kmeans", "Train CPU to k-means (s)", "{:.0f}"),
)
#: Columns shown on the console (the CSV has all of :data:`METRICS`); what each user gets sits beside the EE.
CONSOLE_COLUMNS = ("deployment_ee", "coverage", "jain_index", "p5_rate", "episode_ee", "fraction_of_optimized",
                   "normalized_score", "train_wall_s")
#: Console columns added when a row's setting has ``objective="ee_qos"`` (under "ee" they repeat the EE columns).
QOS_OBJECTIVE_COLUMNS = ("objective", "fraction_of_optimized_objective")
#: The per-user metrics of a result: column -> suffix of its key (``deployment_<suffix>`` in an evaluation,
#: ``<reference>_<suffix>`` in a reference file).
PER_USER_COLUMNS = {"objective": "objective_mbit_per_j", "coverage": "coverage", "jain_index": "jain_index",
                    "median_rate": "median_rate_mbps", "p5_rate": "p5_rate_mbps"}
_EVAL_KEYS = {
    "deployment_ee": "deployment_ee_mbit_per_j",
    **{name: f"deployment_{suffix}" for name, suffix in PER_USER_COLUMNS.items()},
    "episode_ee": "episode_ee_mbit_per_j",
    "capacity": "episode_capacity_mbps",
    "energy": "episode_power_w",
    "final_capacity": "final_capacity_mbps",
    "final_energy": "final_power_w",
}
#: The energy-aware heuristic references (``env.evaluation.energy_aware_policy``): reference name -> prefix of
#: its ``*_episode_ee_mbit_per_j`` / ``*_deployment_ee_mbit_per_j`` fields in a reference file.
HEURISTIC_REFERENCES = {"heuristic_kmeans": "heuristic_kmeans", "heuristic_kmeans_snapped": "heuristic_kmeans_snapped",
                        "heuristic_optimized": "heuristic_optimized"}
#: The reference layouts: reference name -> its EE key in a reference file.
LAYOUT_REFERENCES = {"random": "random_ee_mbit_per_j", "kmeans": "kmeans_ee_mbit_per_j",
                     "kmeans_snapped": "kmeans_snapped_ee_mbit_per_j",
                     "kmeans_snapped_best": "kmeans_snapped_best_ee_mbit_per_j",
                     "optimized": "optimized_ee_mbit_per_j"}
#: How the console names a reference (default: its name).
REFERENCE_LABELS = {"kmeans_snapped": "k-means snapped", "kmeans_snapped_best": "k-means snapped, best restart",
                    "heuristic_kmeans": "heuristic→kmeans", "heuristic_kmeans_snapped": "heuristic→k-means snapped",
                    "heuristic_optimized": "heuristic→optimized"}


def _arr(values: Any) -> np.ndarray:
    """A list from JSON (None for NaN) as a float array."""
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def _ci(values: Sequence[float]) -> tuple[float, float]:
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0 or not np.all(np.isfinite(x)):
        return math.nan, math.nan
    s = mean_confidence_interval(x)
    return s.mean, s.half_width


def episode_metrics(metrics: Mapping[str, Any], refs: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
    """Per-episode arrays of one run (the derived scores need the references of the same episodes)."""
    ev = metrics["evaluation"]
    n = len(ev["deployment_ee_mbit_per_j"])
    # a run evaluated before the per-user metrics existed has NaN for them
    out = {name: _arr(ev[key]) if key in ev else np.full(n, np.nan) for name, key in _EVAL_KEYS.items()}
    if refs is not None and _arr(refs["seeds"]).tolist() == _arr(ev["seeds"]).tolist():
        rnd, km, opt = (_arr(refs[k]) for k in ("random_ee_mbit_per_j", "kmeans_ee_mbit_per_j", "optimized_ee_mbit_per_j"))
        out["fraction_of_optimized"] = fraction_of_optimized(out["deployment_ee"], opt)
        out["normalized_score"] = normalized_score(out["deployment_ee"], rnd, km)
        opt_objective = _arr(refs["optimized_objective_mbit_per_j"]) if "optimized_objective_mbit_per_j" in refs \
            else np.full(n, np.nan)
        out["fraction_of_optimized_objective"] = fraction_of_optimized(out["objective"], opt_objective)
    else:
        for name in ("fraction_of_optimized", "normalized_score", "fraction_of_optimized_objective"):
            out[name] = np.full(n, np.nan)
    for key in ("train_wall_s", "train_cpu_s"):
        out[key] = np.full(n, float(metrics.get(key, np.nan)))
    return out


def aggregate(
    train: Iterable[TrainSpec],
    references: Mapping[str, ReferenceSpec],
    results: Mapping[str, Mapping[str, Any]],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows per (setting, algorithm) and reference rows per setting.

    Args:
        train: the train specs of the sweep (several seeds per setting and algorithm).
        references: reference spec per setting slug.
        results: key -> loaded metrics (missing keys: unfinished runs, left out of the rows).

    Returns:
        (algorithm rows, reference rows). Each algorithm row has ``setting``, ``config`` (dict), ``algo``, ``name``,
        ``n_seeds``, ``seeds``, ``ci_over`` and ``<metric>_mean`` / ``<metric>_ci95`` for every metric of
        :data:`METRICS`; reference rows have ``reference`` (those of :data:`LAYOUT_REFERENCES`) and
        ``deployment_ee_*``, then, where the reference file has them, the heuristic flights of
        :data:`HEURISTIC_REFERENCES` with ``deployment_ee_*`` and ``episode_ee_*`` (flight included, like the
        learners' episode EE); every reference row has the per-user columns of :data:`PER_USER_COLUMNS` where the
        file has them.
    """
    groups: dict[tuple[str, str], list[TrainSpec]] = {}
    for spec in train:
        groups.setdefault((spec.setting, spec.algo), []).append(spec)
    rows = []
    for (setting, algo), specs in groups.items():
        ref_spec = references.get(setting)
        row = _algorithm_row(setting, algo, specs, results, results.get(ref_spec.key) if ref_spec else None)
        if row is not None:
            rows.append(row)
    ref_rows = []
    for setting, ref_spec in references.items():
        refs = results.get(ref_spec.key)
        if refs is not None:
            ref_rows.extend(_reference_rows(setting, ref_spec, refs))
    return rows, ref_rows


def _algorithm_row(setting: str, algo: str, specs: Sequence[TrainSpec], results: Mapping[str, Mapping[str, Any]],
                   refs: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The row of one (setting, algorithm) over its finished seeds (None: none finished); the interval is over the
    per-seed means, or over the episodes of a single seed."""
    per_seed: dict[str, list[float]] = {name: [] for name, *_ in METRICS}
    episodes: dict[str, list[float]] = {name: [] for name, *_ in METRICS}
    seeds, curves, reaches = [], [], []
    for spec in sorted(specs, key=lambda s: s.seed):
        metrics = results.get(spec.key)
        if metrics is None:
            continue
        seeds.append(spec.seed)
        em = episode_metrics(metrics, refs)
        for name in per_seed:
            per_seed[name].append(float(np.mean(em[name])))
            episodes[name].extend(em[name].tolist())
        curve = metrics.get("learning_curve", [])
        curves.append(curve)
        reached = first_reach(curve, _curve_kmeans_ee(spec, refs))
        if reached is not None:
            reaches.append(reached)
    if not seeds:
        return None
    config = specs[0].config
    row: dict[str, Any] = {
        "setting": setting,
        "config": config,
        "config_desc": describe_config(config),
        "algo": algo,
        "name": display_name(algo),
        "n_seeds": len(seeds),
        "seeds": seeds,
        "ci_over": "seeds" if len(seeds) > 1 else "episodes",
    }
    for name, *_ in METRICS:
        sample = per_seed[name] if len(seeds) > 1 else episodes[name]
        if name in ("train_wall_s", "train_cpu_s"):
            sample = per_seed[name]  # one value per run: its spread over episodes would be zero
        row[f"{name}_mean"], row[f"{name}_ci95"] = _ci(sample)
    row["kmeans_reached"] = len(reaches)
    for name, *_ in REACH_COLUMNS:
        sample = [r[name] for r in reaches]
        row[f"{name}_mean"], row[f"{name}_ci95"] = _ci(sample) if sample else (math.nan, math.nan)
    row["learning_curve"] = aggregate_curves(curves)
    return row


def _curve_kmeans_ee(spec: TrainSpec, refs: Mapping[str, Any] | None) -> float:
    """k-means' mean deployment EE on the episodes of ``spec``'s learning curve (its first ``curve_episodes``
    evaluation episodes); NaN where the references do not hold those episodes."""
    k = spec.eval.curve_episodes
    if refs is None or k <= 0 or "kmeans_ee_mbit_per_j" not in refs:
        return math.nan
    ref_seeds = _arr(refs["seeds"])[:k].tolist()
    if ref_seeds != list(range(spec.eval.seed, spec.eval.seed + k)):
        return math.nan
    return float(np.mean(_arr(refs["kmeans_ee_mbit_per_j"])[:k]))


def first_reach(curve: Sequence[Mapping[str, float]], threshold_mbit_per_j: float) -> dict[str, float] | None:
    """The first point of a learning curve whose deployment EE is at least ``threshold_mbit_per_j``, as
    ``{"steps_to_kmeans", "train_wall_s_to_kmeans", "train_cpu_s_to_kmeans"}`` (times NaN on a curve recorded
    without them); None if no point reaches it or the threshold is NaN."""
    if not math.isfinite(threshold_mbit_per_j):
        return None
    for point in sorted(curve, key=lambda p: int(p["env_steps"])):
        if float(point["deployment_ee_mbit_per_j"]) >= threshold_mbit_per_j:
            return {"steps_to_kmeans": float(point["env_steps"]),
                    "train_wall_s_to_kmeans": float(point.get("train_wall_s", math.nan)),
                    "train_cpu_s_to_kmeans": float(point.get("train_cpu_s", math.nan))}
    return None


def _reference_rows(setting: str, ref_spec: ReferenceSpec, refs: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The reference rows of one setting: the layouts, then the heuristic flights, each with what its users get,
    where the file has them (a file written before a reference existed: delete it to recompute)."""
    base = {"setting": setting, "config": ref_spec.config, "config_desc": describe_config(ref_spec.config)}
    out = []

    def per_user(ref_name: str) -> dict[str, float]:
        cells = {}
        for name, suffix in PER_USER_COLUMNS.items():
            if f"{ref_name}_{suffix}" in refs:
                cells[f"{name}_mean"], cells[f"{name}_ci95"] = _ci(_arr(refs[f"{ref_name}_{suffix}"]))
        return cells

    for ref_name, key in LAYOUT_REFERENCES.items():
        if key not in refs:
            continue
        mean, half = _ci(_arr(refs[key]))
        out.append({**base, "reference": ref_name, "deployment_ee_mean": mean, "deployment_ee_ci95": half,
                    **per_user(ref_name), "n_episodes": len(refs[key])})
    for ref_name, prefix in HEURISTIC_REFERENCES.items():
        dep_key, ep_key = f"{prefix}_deployment_ee_mbit_per_j", f"{prefix}_episode_ee_mbit_per_j"
        if dep_key not in refs or ep_key not in refs:
            continue
        mean, half = _ci(_arr(refs[dep_key]))
        ep_mean, ep_half = _ci(_arr(refs[ep_key]))
        out.append({**base, "reference": ref_name, "deployment_ee_mean": mean, "deployment_ee_ci95": half,
                    "episode_ee_mean": ep_mean, "episode_ee_ci95": ep_half, **per_user(ref_name),
                    "n_episodes": len(refs[dep_key])})
    return out


def aggregate_curves(curves: Sequence[Sequence[Mapping[str, float]]]) -> dict[str, list[float]]:
    """Mean and 95 % CI over seeds of the learning curves, on the env steps every seed recorded."""
    if not curves:
        return {"env_steps": [], "deployment_ee_mean": [], "deployment_ee_ci95": [], "episode_ee_mean": [],
                "episode_ee_ci95": []}
    common = sorted(set.intersection(*[{int(p["env_steps"]) for p in c} for c in curves]))
    out: dict[str, list[float]] = {"env_steps": common}
    for metric, key in (("deployment_ee", "deployment_ee_mbit_per_j"), ("episode_ee", "episode_ee_mbit_per_j")):
        means, halves = [], []
        for step in common:
            vals = [next(float(p[key]) for p in c if int(p["env_steps"]) == step) for c in curves]
            m, h = _ci(vals) if len(vals) > 1 else (vals[0], math.nan)
            means.append(m)
            halves.append(h)
        out[f"{metric}_mean"], out[f"{metric}_ci95"] = means, halves
    return out


# ============================================================================================== formatting
def fmt(mean: float, half: float | None, pattern: str) -> str:
    """``mean ± half`` with the metric's format; NaN shows as ``-``."""
    if mean is None or not math.isfinite(mean):
        return "-"
    text = pattern.format(mean)
    if half is not None and math.isfinite(half):
        text += " ± " + pattern.format(half).lstrip()
    return text


def headline(rows: Sequence[Mapping[str, Any]], ref_rows: Sequence[Mapping[str, Any]]) -> str:
    """The answer to "which algorithm deploys best, and by how much?" for one setting."""
    ranked = sorted((r for r in rows if math.isfinite(r["deployment_ee_mean"])), key=lambda r: -r["deployment_ee_mean"])
    if not ranked:
        return "no finished runs"
    best = ranked[0]
    parts = [f"Best deployment: {best['name']} with {fmt(best['deployment_ee_mean'], best['deployment_ee_ci95'], '{:.3f}')}"
             f" Mbit/J (n={best['n_seeds']} seed(s))"]
    if len(ranked) > 1:
        second = ranked[1]
        gap = best["deployment_ee_mean"] - second["deployment_ee_mean"]
        rel = gap / second["deployment_ee_mean"] if second["deployment_ee_mean"] else math.nan
        overlap = _overlap(best, second)
        parts.append(f"{gap:+.3f} Mbit/J ({rel:+.1%}) over {second['name']}"
                     + (" -- the 95% CIs overlap: not a significant ordering" if overlap else
                        " -- the 95% CIs do not overlap"))
    refs = {r["reference"]: r["deployment_ee_mean"] for r in ref_rows}
    if "kmeans" in refs and math.isfinite(refs["kmeans"]) and refs["kmeans"]:
        parts.append(f"{best['deployment_ee_mean'] / refs['kmeans']:.0%} of k-means")
    if "optimized" in refs and refs["optimized"] is not None and math.isfinite(refs["optimized"]) and refs["optimized"]:
        parts.append(f"{best['deployment_ee_mean'] / refs['optimized']:.0%} of the optimized layout")
    return "; ".join(parts) + "."


def _overlap(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    ha, hb = a["deployment_ee_ci95"], b["deployment_ee_ci95"]
    if not (math.isfinite(ha) and math.isfinite(hb)):
        return True
    return a["deployment_ee_mean"] - ha <= b["deployment_ee_mean"] + hb


def print_table(rows: Sequence[Mapping[str, Any]], ref_rows: Sequence[Mapping[str, Any]], title: str,
                file: Any = None) -> None:
    """Print the per-algorithm table (rich when the output is a terminal, plain text otherwise)."""
    import sys

    file = file or sys.stdout
    shown = set(CONSOLE_COLUMNS)
    if any((r.get("config") or {}).get("objective") == "ee_qos" for r in (*rows, *ref_rows)):
        shown.update(QOS_OBJECTIVE_COLUMNS)
    headers = ["Algorithm", "Seeds"] + [h for name, h, _ in METRICS if name in shown] + ["Reached k-means (CPU s)"]
    body = []
    for r in sorted(rows, key=lambda r: -(r["deployment_ee_mean"] if math.isfinite(r["deployment_ee_mean"]) else -1e9)):
        cells = [r["name"], str(r["n_seeds"])]
        for name, _, pattern in METRICS:
            if name in shown:
                cells.append(fmt(r[f"{name}_mean"], r[f"{name}_ci95"], pattern))
        cells.append(_reach_cell(r))
        body.append(cells)
    for r in ref_rows:
        cells = [f"reference: {REFERENCE_LABELS.get(r['reference'], r['reference'])}", "-"]
        for name, _, pattern in METRICS:  # the columns a reference row has (EEs and what its users get)
            if name in shown:
                cells.append(fmt(r[f"{name}_mean"], r.get(f"{name}_ci95"), pattern) if f"{name}_mean" in r else "-")
        body.append(cells + ["-"])
    note = ("mean ± 95% CI over seeds" if all(r["ci_over"] == "seeds" for r in rows)
            else "mean ± 95% CI (over episodes where only one seed)")
    try:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=title, caption=note, show_lines=False)
        for i, h in enumerate(headers):
            table.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
        for cells in body:
            table.add_row(*cells)
        # a pipe or log file gets a fixed wide layout instead of rich's 80 columns, which would wrap every cell
        is_tty = hasattr(file, "isatty") and file.isatty()
        Console(file=file, width=None if is_tty else 220).print(table)
    except ImportError:  # rich is a dependency, but a plain table is enough if it is missing
        print(plain_table(headers, body, title, note), file=file)


def _reach_cell(row: Mapping[str, Any]) -> str:
    """``"k/n: cpu"``: how many seeds' curves reached k-means, and the training CPU seconds it took them."""
    reached = row.get("kmeans_reached")
    if reached is None:
        return "-"
    text = f"{reached}/{row['n_seeds']}"
    if reached:
        text += ": " + fmt(row["train_cpu_s_to_kmeans_mean"], row["train_cpu_s_to_kmeans_ci95"], "{:.0f}")
    return text


def plain_table(headers: Sequence[str], body: Sequence[Sequence[str]], title: str = "", note: str = "") -> str:
    widths = [max(len(h), *(len(row[i]) for row in body)) if body else len(h) for i, h in enumerate(headers)]
    lines = [title] if title else []
    lines.append("  ".join(h.ljust(w) for h, w in zip(headers, widths)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in body]
    if note:
        lines.append(note)
    return "\n".join(lines)


# ============================================================================================== files
def flat_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row without the nested parts (config dict, learning curve), for CSV."""
    return {k: v for k, v in row.items() if k not in ("config", "learning_curve", "seeds")} | {
        "seeds": " ".join(str(s) for s in row.get("seeds", []))
    }


def write_csv(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``rows`` (dicts) as CSV atomically (temp file + rename); columns are the union of the keys."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for r in rows:
        for k in r:
            if k not in columns:
                columns.append(k)
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    return path


def write_results(out_dir: str | os.PathLike[str], stem: str, rows: Sequence[Mapping[str, Any]],
                  ref_rows: Sequence[Mapping[str, Any]], extra: Mapping[str, Any] | None = None) -> list[Path]:
    """``<stem>.csv`` (algorithms then references) and ``<stem>.json`` (everything, with learning curves)."""
    out_dir = Path(out_dir)
    csv_rows = [flat_row(r) for r in rows] + [flat_row(r) for r in ref_rows]
    paths = [write_csv(out_dir / f"{stem}.csv", csv_rows)]
    doc = {"rows": list(rows), "references": list(ref_rows), **(extra or {})}
    write_json_atomic(out_dir / f"{stem}.json", doc)
    paths.append(out_dir / f"{stem}.json")
    return paths
