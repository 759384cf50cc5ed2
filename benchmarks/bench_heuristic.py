"""The energy-aware heuristic reference against the other references, on the evaluation episodes of the CLI.

Prints the min-energy speed of the config, then per reference the mean over ``--episodes`` evaluation episodes
(reset seeds ``--seed`` ...; the CLI's default evaluation episodes) of the episode EE (mean per-step EE, flight
included) and the deployment EE (hover EE of the final layout), all through
:func:`env.evaluation.evaluate_deployment_policy` on the same UE layout and transmit powers. Also the same
straight-line flight at other cruise speeds, and :func:`~env.evaluation.fly_to_layout_policy` (full speed per
axis) to the sites in index order and to the assigned sites, to separate what the assignment and what the speed do.

Usage::

    python benchmarks/bench_heuristic.py                 # default config (10 AeBSs, 100 UEs, urban), 10 episodes
    python benchmarks/bench_heuristic.py --n-aebs 4 --n-ues 30 --speeds 10,30,100
"""

from __future__ import annotations

import argparse

import numpy as np

from env import AeBSConfig, MultiAeBSJointEnv
from env.evaluation import (
    energy_aware_policy,
    evaluate_deployment_policy,
    fly_to_layout_policy,
    hover_policy,
    reference_scores,
)
from env.physics import propulsion_power
from env.references import assign_sites, max_speed_mps, min_energy_speed_mps
from experiments.specs import DEFAULT_EVAL_SEED


def _parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=DEFAULT_EVAL_SEED, help="reset seed of the first episode")
    parser.add_argument("--n-aebs", type=int, default=10)
    parser.add_argument("--n-ues", type=int, default=100)
    parser.add_argument("--optimizer-starts", type=int, default=8, help="0 skips the optimizer")
    parser.add_argument("--speeds", default="10,25,35,50,70,100", help="other cruise speeds (m/s) to compare")
    return parser.parse_args(argv)


def _run(policies: list, config: AeBSConfig, seed: int, sites: list | None = None) -> tuple[float, float, int, str]:
    """Mean episode EE, mean deployment EE, total collisions and AeBSs that ended on a site (of all episodes'),
    one policy per episode (episode k: reset seed seed + k)."""
    runs = [evaluate_deployment_policy(p, config, n_episodes=1, seed=seed + k) for k, p in enumerate(policies)]
    arrived = "-"
    if sites is not None:
        gap_m = [np.linalg.norm(r.final_layouts[0][:, None] - x[None], axis=-1).min(axis=1) for r, x in zip(runs, sites)]
        arrived = f"{int(sum(np.sum(g < 1e-6) for g in gap_m))}/{config.n_aebs * len(runs)}"
    return (float(np.mean([r.episode_ee_mbit_per_j[0] for r in runs])),
            float(np.mean([r.deployment_ee_mbit_per_j[0] for r in runs])),
            int(sum(int(r.collisions[0]) for r in runs)), arrived)


def main(argv: list[str] | None = None) -> None:
    args = _parse_args(argv)
    config = AeBSConfig(n_aebs=args.n_aebs, n_ues=args.n_ues)
    v_star = min_energy_speed_mps(config)
    p_star_w = float(propulsion_power(v_star, config))
    print(f"min-energy speed {v_star:.4f} m/s (cap {max_speed_mps(config):g} m/s): P = {p_star_w:.2f} W, "
          f"P/V = {p_star_w / v_star:.3f} J/m; hover P(0) = {float(propulsion_power(0.0, config)):.2f} W; "
          f"{config.max_steps} steps reach {config.max_steps * v_star * config.dt_s:.0f} m")
    budget = args.optimizer_starts or None
    refs = reference_scores(config, seed=args.seed, n_episodes=args.episodes, optimizer_starts=budget)
    n = args.episodes
    print(f"\n{n} episodes, reset seeds {args.seed}..{args.seed + n - 1}, config: M={config.n_aebs}, "
          f"U={config.n_ues}, {config.scenario}")
    print("| reference | episode EE (Mbit/J) | deployment EE (Mbit/J) | collisions | AeBSs on a site at the end |\n"
          "|---|---|---|---|---|")
    print(f"| random layouts (hover) | - | {refs.random_ee_mbit_per_j.mean():.3f} | - | - |")
    print(f"| k-means layout (hover) | - | {refs.kmeans_ee_mbit_per_j.mean():.3f} | - | - |")
    print(f"| optimized layout (hover) | - | {np.mean(refs.optimized_ee_mbit_per_j):.3f} | - | - |")
    ep, dep, col, _ = _run([hover_policy] * n, config, args.seed)
    print(f"| hover at the initial layout | {ep:.3f} | {dep:.3f} | {col} | - |")
    env = MultiAeBSJointEnv(config)
    speeds = [float(s) for s in args.speeds.split(",") if s]
    site_sets = [("k-means", refs.kmeans_layouts)] + ([("optimized", refs.optimized_layouts)] if budget else [])
    for name, layouts in site_sets:
        ep, dep, col, arr = _run([energy_aware_policy(x) for x in layouts], config, args.seed, list(layouts))
        print(f"| **heuristic to {name} sites, {v_star:.2f} m/s** | {ep:.3f} | {dep:.3f} | {col} | {arr} |")
        for v in sorted(speeds):
            ep, dep, col, arr = _run([energy_aware_policy(x, speed_mps=v) for x in layouts], config, args.seed,
                                     list(layouts))
            print(f"| same, straight at {v:g} m/s | {ep:.3f} | {dep:.3f} | {col} | {arr} |")
        ep, dep, col, arr = _run([fly_to_layout_policy(x) for x in layouts], config, args.seed, list(layouts))
        print(f"| fly_to_layout_policy to {name} sites, index order | {ep:.3f} | {dep:.3f} | {col} | {arr} |")
        assigned = []
        for k, x in enumerate(layouts):
            env.reset(seed=args.seed + k)
            assigned.append(x[assign_sites(env.aebs_xy, x)])
        ep, dep, col, arr = _run([fly_to_layout_policy(x) for x in assigned], config, args.seed, assigned)
        print(f"| fly_to_layout_policy to {name} sites, assigned | {ep:.3f} | {dep:.3f} | {col} | {arr} |")


if __name__ == "__main__":
    main()
