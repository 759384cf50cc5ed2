"""Why the site hint's sites are worth less than the reference "k-means snapped, best restart" (issue 21).

Both keep the best of 10 k-means-snapped restarts by the hover objective. The hint
(``site_hint="kmeans_snapped_best"``, :func:`env.references.hint_sites`) draws its restarts from one fixed seed
(:data:`env.references.heuristic.HINT_KMEANS_SEED`) and scores them with every AeBS at the mean transmit power; the
reference draws them from each episode's own reference stream and scores them at the episode's powers. On the
evaluation episodes (the UE layout and powers a learner is scored on) this prints the hover EE of each of the four
combinations, then of the hint's choice with other seeds and more restarts: which difference is worth what.

Each layout is scored as the references are: site i with the transmit power of AeBS i. The env gives each AeBS
its site by the heuristic's assignment from its initial position, so the hint as the learners fly it (the zero
residual) pairs sites and powers differently; the next column is that value, for the hint's own seed, and the last
the CPU time of computing the hint's sites (``hint_sites``, what a deployment on a new layout pays before its first
step), the median over ``--repeats`` rounds of the mean over the episodes.

    python benchmarks/hint_restarts.py --seed 100000 --episodes 10
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import env.references as refs
from env import AeBSConfig, MultiAeBSJointEnv, qos
from env.evaluation.references import _REFERENCE_SALT, _episode_state
from env.evaluation.statistics import mean_confidence_interval
from env.physics import evaluate_deployment
from env.references.heuristic import HINT_KMEANS_SEED


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=100_000, help="reset seed of the first episode (default 100000)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--restarts", type=int, nargs="*", default=[10, 50, 100], metavar="N")
    parser.add_argument("--hint-seeds", type=int, nargs="*", default=[0, 1, 2], metavar="S")
    parser.add_argument("--repeats", type=int, default=5, help="timing rounds of the hint (median reported)")
    args = parser.parse_args()
    cfg = AeBSConfig()
    episodes = [(s, *_episode_state(cfg, s)) for s in range(args.seed, args.seed + args.episodes)]

    def scored(layouts: list[np.ndarray], powers: list[np.ndarray]) -> str:
        """Hover EE (mean ± 95% t-interval over the episodes) and what the users get (means) of one layout each."""
        ee, users = [], []
        for xy, (_, ue_xy, _), tx_w in zip(layouts, episodes, powers, strict=True):
            metrics = evaluate_deployment(xy, ue_xy, tx_w, cfg)
            ee.append(float(metrics.energy_efficiency) * 1e-6)
            users.append(qos.per_user_metrics(metrics, cfg))
        s = mean_confidence_interval(ee)
        mean = {k: float(np.mean([u[k] for u in users])) for k in ("coverage", "jain_index", "p5_rate_mbps")}
        return (f"{s.mean:.3f} ± {s.half_width:.3f} | {100 * mean['coverage']:.1f}% | {mean['jain_index']:.2f} | "
                f"{mean['p5_rate_mbps']:.1f}")

    def hover_ee(pick) -> str:  # noqa: ANN001
        return scored([pick(seed, ue_xy, tx_w) for seed, ue_xy, tx_w in episodes], [tx for _, _, tx in episodes])

    def stream(seed: int) -> np.random.Generator:  # the reference's: streams[3] of the episode (as k-means snapped)
        return np.random.default_rng(np.random.SeedSequence([_REFERENCE_SALT, seed]).spawn(4)[3])

    def best(rng, ue_xy, tx_w, n_init=10):  # noqa: ANN001, ANN202
        return refs.kmeans_snapped_layout(ue_xy, cfg, rng, n_init=n_init, select="objective", tx_power_w=tx_w)

    print(f"hover EE (Mbit/J) and what the users get on the episodes of reset seeds {args.seed}..{args.seed + args.episodes - 1}, "
          "mean ± 95% t-interval over episodes")
    def as_flown(n_init: int) -> str:  # the env's hint, each site with the power of the AeBS assigned to it
        hinted = cfg.replace(site_hint="kmeans_snapped_best", hint_restarts=n_init)
        sites, powers = [], []
        for seed, _, _ in episodes:
            env = MultiAeBSJointEnv(hinted)
            env.reset(seed=seed)
            sites.append(env.sim.site_xy.copy())
            powers.append(env.sim.tx_power_w.copy())
        flown = scored(sites, powers)
        rounds = []
        for _ in range(args.repeats):
            start = time.process_time()
            for _, ue_xy, _ in episodes:
                refs.hint_sites(ue_xy, hinted)
            rounds.append((time.process_time() - start) / len(episodes) * 1e3)
        return f"{flown} | {statistics.median(rounds):.1f}"

    print("| restarts drawn from | scored at | restarts | EE (Mbit/J) | coverage | Jain's index | 5th pct (Mbit/s) "
          "| as the env's hint assigns the sites: EE | coverage | Jain's index | 5th pct | hint's CPU ms per layout |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|")
    fixed = HINT_KMEANS_SEED
    print(f"| the hint's seed {fixed} | the mean power (the hint) | 10 | "
          f"{hover_ee(lambda s, u, t: best(np.random.default_rng(fixed), u, None))} | {as_flown(10)} |")
    print(f"| the hint's seed {fixed} | the episode's powers | 10 | "
          f"{hover_ee(lambda s, u, t: best(np.random.default_rng(fixed), u, t))} | – | – | – | – | – |")
    print(f"| the episode's stream | the mean power | 10 | {hover_ee(lambda s, u, t: best(stream(s), u, None))} "
          "| – | – | – | – | – |")
    print("| the episode's stream | the episode's powers (the reference) | 10 | "
          f"{hover_ee(lambda s, u, t: best(stream(s), u, t))} | – | – | – | – | – |")
    for n in args.restarts:
        for hint_seed in args.hint_seeds:
            flown = as_flown(n) if hint_seed == fixed else "– | – | – | – | –"
            print(f"| seed {hint_seed} | the mean power | {n} | "
                  f"{hover_ee(lambda s, u, t, g=hint_seed, n=n: best(np.random.default_rng(g), u, None, n))} "
                  f"| {flown} |")


if __name__ == "__main__":
    main()
