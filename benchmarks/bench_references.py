"""Benchmark of the reference layouts (docs/MODEL.md §5): random mean, k-means and optimized hover EE per UE seed.

Prints a markdown table. By default the process pins itself to CPU 0, so the optimizer's wall time is a
one-core figure (the requirement is <= 60 s per layout on one core).

Usage::

    python benchmarks/bench_references.py                    # §5 urban setting, 3 UE seeds, default budget
    python benchmarks/bench_references.py --seeds 5 --scenario highrise_urban --budget 8

UE layout of seed s: ``sample_ues(config, default_rng(s))`` (the env's rule with ue_seed = s); transmit powers:
``sample_tx_power(config, default_rng([s, 1]))``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from env.config import SCENARIOS, AeBSConfig
from env.physics import evaluate_deployment
from env.references import kmeans_layout, mean_random_ee, optimize_layout, sample_tx_power, sample_ues


def _parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="number of UE seeds (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="first UE seed (default 0)")
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="urban")
    parser.add_argument("--n-aebs", type=int, default=AeBSConfig.n_aebs)
    parser.add_argument("--n-ues", type=int, default=AeBSConfig.n_ues)
    parser.add_argument("--budget", type=int, default=None, help="optimizer starts (default: optimize_layout's)")
    parser.add_argument("--time-limit", type=float, default=60.0, help="optimizer time limit per layout, s")
    parser.add_argument("--n-random", type=int, default=500, help="random layouts per seed for the mean (default 500)")
    parser.add_argument("--cpu", type=int, default=0, help="pin the process to this CPU (-1: do not pin)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = _parse_args(argv)
    if args.seeds < 1:
        raise SystemExit("--seeds must be >= 1")
    if args.cpu >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})  # one core: BLAS threads, if any, share it
    config = AeBSConfig(scenario=args.scenario, n_aebs=args.n_aebs, n_ues=args.n_ues)
    budget_kw = {} if args.budget is None else {"n_starts": args.budget}

    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        cfg = config.replace(ue_seed=seed)
        ue = sample_ues(cfg, np.random.default_rng(seed))
        tx = sample_tx_power(cfg, np.random.default_rng([seed, 1]))
        rand_ee = mean_random_ee(ue, tx, cfg, np.random.default_rng([seed, 2]), n_layouts=args.n_random)
        km = kmeans_layout(ue, cfg, np.random.default_rng([seed, 3]))
        km_ee = float(evaluate_deployment(km, ue, tx, cfg).energy_efficiency)
        res = optimize_layout(ue, tx, cfg, np.random.default_rng([seed, 4]), time_limit_s=args.time_limit, **budget_kw)
        rows.append((seed, rand_ee, km_ee, res.energy_efficiency, res.wall_time_s, res.cpu_time_s, res.n_evaluations,
                     res.n_starts, res.timed_out))

    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    print(f"scenario={config.scenario} M={config.n_aebs} U={config.n_ues} N_b={config.n_beams} "
          f"random layouts={args.n_random} budget={args.budget or 'default'} time_limit={args.time_limit} s "
          f"cpus={affinity} numpy={np.__version__} python={platform.python_version()} "
          f"({time.strftime('%Y-%m-%d')})")
    print()
    print("| UE seed | random EE (Mbit/J) | k-means EE | optimized EE | opt / random | k-means / random "
          "| opt wall (s) | opt CPU (s) | evaluations | starts |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for seed, rand_ee, km_ee, opt_ee, wall_s, cpu_s, n_eval, n_starts, timed_out in rows:
        flag = " (time limit)" if timed_out else ""
        print(f"| {seed} | {rand_ee / 1e6:.3f} | {km_ee / 1e6:.3f} | {opt_ee / 1e6:.3f} | {opt_ee / rand_ee:.2f} "
              f"| {km_ee / rand_ee:.2f} | {wall_s:.1f}{flag} | {cpu_s:.1f} | {n_eval} | {n_starts} |")
    arr = np.array([r[1:6] for r in rows])
    ratio_opt = arr[:, 2] / arr[:, 0]
    ratio_km = arr[:, 1] / arr[:, 0]
    print(f"| **mean** | {arr[:, 0].mean() / 1e6:.3f} | {arr[:, 1].mean() / 1e6:.3f} | {arr[:, 2].mean() / 1e6:.3f} "
          f"| **{ratio_opt.mean():.2f}** ({ratio_opt.min():.2f}-{ratio_opt.max():.2f}) "
          f"| {ratio_km.mean():.2f} | {arr[:, 3].mean():.1f} (max {arr[:, 3].max():.1f}) "
          f"| {arr[:, 4].mean():.1f} (max {arr[:, 4].max():.1f}) | | |")


if __name__ == "__main__":
    main()
