"""What the references give each user, and what serving everyone costs (docs/MODEL.md §10).

For each minimum rate (default 5, 10 and 20 Mbit/s) on the evaluation episodes of the default scenario (episode k:
the UE layout and the transmit powers of an env reset with seed k, as ``reference_scores`` uses), it scores

* random layouts (the mean over ``--random-layouts`` of them), k-means and k-means snapped (each AeBS moved onto its
  nearest UE);
* the optimizer under ``objective="ee"`` (the paper's, unconstrained: one layout whatever the minimum rate) and
  under ``objective="ee_qos"`` (every UE at or above the minimum first, then EE), ``--budget`` starts each,

and prints one markdown table per minimum rate: EE, coverage, Jain's index, median and 5th-percentile rate, the
mean relative rate shortfall (what ``ee_qos`` penalises), and the
structure of the layout (the AeBSs serving more UEs than they have beams, and the largest load), mean ± 95 %
t-interval over the episodes.

Usage::

    python benchmarks/qos_references.py                      # 10 episodes, 5/10/20 Mbit/s, budget 16 (~5 min)
    python benchmarks/qos_references.py --episodes 3 --min-rates 10 --budget 4
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from env import AeBSConfig, MultiAeBSParallelEnv
from env import references as refs
from env.evaluation.statistics import mean_confidence_interval
from env.physics import evaluate_deployment

COLUMNS = (("ee", "EE (Mbit/J)", "{:.2f}"), ("coverage", "coverage", "{:.1%}"), ("jain", "Jain", "{:.2f}"),
           ("median", "median (Mbit/s)", "{:.1f}"), ("p5", "5th pct (Mbit/s)", "{:.1f}"), ("shortfall", "rate shortfall", "{:.3f}"),
           ("sinks", "AeBSs with N_m > N_b", "{:.1f}"), ("max_load", "largest N_m", "{:.1f}"), ("wall_s", "wall (s)", "{:.2f}"))


def _row(metrics, config: AeBSConfig) -> dict[str, float]:
    load = metrics.ues_per_aebs
    return {"ee": float(np.mean(metrics.energy_efficiency)) * 1e-6, "coverage": float(np.mean(metrics.coverage)),
            "jain": float(np.mean(metrics.jain_index)), "median": float(np.mean(metrics.median_rate_bps)) * 1e-6,
            "p5": float(np.mean(metrics.p5_rate_bps)) * 1e-6, "shortfall": float(np.mean(metrics.rate_shortfall)),
            "sinks": float(np.mean(np.sum(load > config.n_beams, axis=-1))),
            "max_load": float(np.mean(np.max(load, axis=-1)))}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--min-rates", type=float, nargs="+", default=[5.0, 10.0, 20.0], help="Mbit/s")
    parser.add_argument("--budget", type=int, default=16, help="optimizer starts")
    parser.add_argument("--random-layouts", type=int, default=100)
    args = parser.parse_args(argv)

    base = AeBSConfig()
    episodes = []
    for k in range(args.episodes):
        env = MultiAeBSParallelEnv(base)
        env.reset(seed=k)
        episodes.append((env.ue_xy.copy(), env.tx_power_w.copy()))
    # the layouts that do not depend on the minimum rate, once per episode
    fixed = []
    for k, (ue, tx) in enumerate(episodes):
        t0 = time.perf_counter()
        km = refs.kmeans_layout(ue, base, k)
        t_km = time.perf_counter() - t0
        t0 = time.perf_counter()
        snapped = refs.kmeans_snapped_layout(ue, base, k)
        t_snap = time.perf_counter() - t0
        t0 = time.perf_counter()
        opt = refs.optimize_layout(ue, tx, base, k, n_starts=args.budget).layout
        t_opt = time.perf_counter() - t0
        fixed.append({"random": (refs.random_layouts(base, [k, 1], args.random_layouts), 0.0), "k-means": (km, t_km),
                      "k-means snapped": (snapped, t_snap), "optimizer, ee": (opt, t_opt)})

    print(f"command: python benchmarks/qos_references.py --episodes {args.episodes} --min-rates "
          f"{' '.join(f'{r:g}' for r in args.min_rates)} --budget {args.budget} --random-layouts {args.random_layouts}")
    for rate_mbps in args.min_rates:
        cfg = base.replace(min_rate_bps=rate_mbps * 1e6)
        qos_cfg = cfg.replace(objective="ee_qos")
        rows: dict[str, list[dict[str, float]]] = {}
        for k, (ue, tx) in enumerate(episodes):
            for name, (xy, wall_s) in fixed[k].items():
                rows.setdefault(name, []).append(_row(evaluate_deployment(xy, ue, tx, cfg), cfg) | {"wall_s": wall_s})
            t0 = time.perf_counter()
            res = refs.optimize_layout(ue, tx, qos_cfg, k, n_starts=args.budget)
            wall_s = time.perf_counter() - t0
            rows.setdefault("optimizer, ee_qos", []).append(
                _row(evaluate_deployment(res.layout, ue, tx, cfg), cfg) | {"wall_s": wall_s})
        print(f"\n### minimum rate {rate_mbps:g} Mbit/s ({args.episodes} episodes, mean ± 95% CI)\n")
        print("| layout | " + " | ".join(h for _, h, _ in COLUMNS) + " |")
        print("|---" * (len(COLUMNS) + 1) + "|")
        for name, values in rows.items():
            cells = []
            for key, _, pattern in COLUMNS:
                s = mean_confidence_interval(np.array([v[key] for v in values]))
                cells.append(f"{pattern.format(s.mean)} ± {pattern.format(s.half_width)}")
            print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
