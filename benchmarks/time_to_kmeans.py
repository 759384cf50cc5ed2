"""When each learner of a ``compare`` run reaches k-means: training steps, wall and CPU seconds (issue 23).

Reads the ``compare.json`` of finished ``sb3-hcmix compare`` runs and prints one markdown table. Two readings:

- **per seed, measured**: rows whose learning-curve points carry their training times (every run since the
  points got them, CHANGELOG) have ``kmeans_reached`` and the ``*_to_kmeans`` columns of ``experiments.tables``:
  the mean over the seeds that reach k-means of their first curve point at or above it;
- **mean curve, estimated**: every row, also the older ones: the first point of the seeds' mean curve at or above
  k-means, on the curve's episodes. Its CPU seconds are estimated as that point's share of the run's steps times
  the run's training CPU seconds, which holds when every env step costs the same (a fixed number of updates per
  vector step; the measured rows check it).

For the older rows the seeds' own curves were not kept, but the mean curve's 95% t-interval bounds them: n values
with mean x̄ and sample standard deviation s lie within x̄ ± s (n − 1) / √n (Samuelson's inequality), and the
interval's half-width is t s / √n, so no seed exceeded x̄ + half-width (n − 1) / t at any point. Where that bound
stays below k-means at every point the row says "0/n (bound)": no seed reached it.

k-means is scored on the curve's episodes (the first ``curve_episodes`` evaluation episodes of the budget), as the
learners are.

    python benchmarks/time_to_kmeans.py docs/results/compare-paper-100k docs/results/compare-paper-ippo ...
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from env import AeBSConfig
from env.evaluation import reference_scores
from experiments.budgets import get_budget
from experiments.tables import REACH_COLUMNS, first_reach, fmt


def kmeans_on_curve_episodes(config: dict[str, Any], curve_episodes: int, seed: int) -> float:
    """k-means' mean deployment EE (Mbit/J) on ``curve_episodes`` episodes from reset seed ``seed``."""
    scores = reference_scores(AeBSConfig.from_dict(config), n_episodes=curve_episodes, seed=seed,
                              n_random_layouts=1, optimizer_starts=None)
    return float(np.mean(scores.kmeans_ee_mbit_per_j))


def mean_curve_reach(curve: dict[str, list[float]], threshold: float) -> float:
    """The env steps of the first point of a mean curve (``compare.json``'s form) at or above ``threshold``
    (NaN: none)."""
    points = [{"env_steps": step, "deployment_ee_mbit_per_j": ee}
              for step, ee in zip(curve["env_steps"], curve["deployment_ee_mean"]) if ee is not None]
    reached = first_reach(points, threshold)
    return math.nan if reached is None else reached["steps_to_kmeans"]


def seed_bound(curve: dict[str, list[float]], n_seeds: int) -> float:
    """The highest deployment EE any of ``n_seeds`` seeds can have had at a point of the mean curve (module
    docstring: Samuelson's inequality through the 95% t-interval); NaN with fewer than 2 seeds or no interval."""
    if n_seeds < 2:
        return math.nan
    t = float(stats.t.ppf(0.975, df=n_seeds - 1))
    bounds = [mean + half * (n_seeds - 1) / t
              for mean, half in zip(curve["deployment_ee_mean"], curve["deployment_ee_ci95"])
              if mean is not None and half is not None and math.isfinite(half)]
    return max(bounds) if bounds else math.nan


def rows_of(path: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    doc = json.loads((path / "compare.json").read_text())
    return doc["rows"], doc["settings"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="output folders of `sb3-hcmix compare` (with compare.json)")
    args = parser.parse_args(argv)
    for d in args.dirs:
        if not (d / "compare.json").is_file():
            print(f"error: {d} has no compare.json (the output folder of `sb3-hcmix compare`)", file=sys.stderr)
            return 2
    print("| algorithm (folder) | seeds reaching k-means | steps, per seed | train wall s, per seed | train CPU s, "
          "per seed | mean curve reaches k-means at (steps) | estimated CPU s (mean curve) | train CPU s, whole run |")
    print("|---|---|---|---|---|---|---|---|")
    thresholds: dict[tuple[str, int], float] = {}
    for d in args.dirs:
        rows, settings = rows_of(d)
        budget = get_budget(settings["budget"])
        for row in rows:
            key = (json.dumps(row["config"], sort_keys=True), budget.eval.curve_episodes)
            if key not in thresholds:
                thresholds[key] = kmeans_on_curve_episodes(row["config"], budget.eval.curve_episodes,
                                                           budget.eval.seed)
            steps = mean_curve_reach(row["learning_curve"], thresholds[key])
            timesteps = float(settings["timesteps"])
            estimate = steps / timesteps * row["train_cpu_s_mean"] if math.isfinite(steps) else math.nan
            if "kmeans_reached" in row:
                reached = f"{row['kmeans_reached']}/{row['n_seeds']}"
                cells = [fmt(row[f"{name}_mean"], row[f"{name}_ci95"], pattern) for name, _, pattern in REACH_COLUMNS]
            else:
                bound = seed_bound(row["learning_curve"], row["n_seeds"])
                reached = f"0/{row['n_seeds']} (bound {bound:.2f})" if bound < thresholds[key] else "not recorded"
                cells = ["-", "-", "-"]
            print(f"| {row['name']} ({d.name}) | {reached} | {' | '.join(cells)} | "
                  f"{fmt(steps, None, '{:,.0f}') if math.isfinite(steps) else 'never'} | {fmt(estimate, None, '{:.0f}')} | "
                  f"{fmt(row['train_cpu_s_mean'], row['train_cpu_s_ci95'], '{:.0f}')} |")
    values = sorted({round(v, 3) for v in thresholds.values()})
    print(f"\nk-means on the curve episodes (Mbit/J): {', '.join(f'{v:.3f}' for v in values)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
