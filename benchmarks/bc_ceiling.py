"""How well can the factored, decentralised actors copy the energy-aware heuristic? (issue 21, demonstrations)

Pure behaviour cloning, no reinforcement: a VDN-DDPG model's buffer is filled with ``--demo-steps`` env steps of the
energy-aware heuristic flying to the k-means-snapped sites (``demonstration_steps``, 4 copies), then its actors are
trained on the behaviour-cloning loss alone (``HCMIXDDPG.behaviour_cloning_loss``, no Q-filter) for ``--bc-steps``
minibatches of 256, and the deterministic policy is scored every quarter on the regular evaluation episodes (seeds
100000..): the deployment EE and what the users get. What the copy reaches bounds what demonstrations can give these
actors: each agent sees its own local observation, while the heuristic assigns the sites from every AeBS's position
at once.

``--q-filter-after N`` measures instead what DDPGfD's Q-filter would let through: the same model (demonstrations in
the buffer, no cloning) trained by reinforcement for N env steps, then the share of 4 demonstration minibatches of 256
on which the critic values the demonstrated joint action above the actors' own. One torch thread::

    python benchmarks/bc_ceiling.py --seeds 0 1 2 3 4 --bc-steps 4000
    python benchmarks/bc_ceiling.py --seeds 0 1 2 3 4 --q-filter-after 6000
    python benchmarks/bc_ceiling.py --seeds 0 1 2 3 4 --bc-steps 4000 --site-hint kmeans_snapped
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th

from env import AeBSConfig
from env.evaluation import evaluate_deployment_policy, mean_confidence_interval
from experiments.algorithms import build_model

METRICS = {"deployment_ee_mbit_per_j": "deployment EE (Mbit/J)", "deployment_coverage": "coverage",
           "deployment_jain_index": "Jain's index", "deployment_p5_rate_mbps": "5th pct rate (Mbit/s)",
           "episode_ee_mbit_per_j": "episode EE (Mbit/J)"}


def summarize(values: dict[str, list[float]]) -> None:
    for key, vals in values.items():
        summary = mean_confidence_interval(np.asarray(vals))
        print(f"{key}: {summary.mean:.3f} ± {summary.half_width:.3f} over {summary.n} seed(s)")


def clone(seed: int, config: AeBSConfig, args: argparse.Namespace, final: dict[str, list[float]]) -> None:
    cpu0 = time.process_time()
    model = build_model("vdn", config, {"demonstration_steps": args.demo_steps, "bc_coef": 1.0,
                                        "bc_q_filter": False}, seed=seed, n_envs=4)
    for step in range(1, args.bc_steps + 1):
        loss = model.behaviour_cloning_loss(256)
        model.actor.optimizer.zero_grad()
        loss.backward(inputs=model._actor_params)
        model.actor.optimizer.step()
        if step % max(1, args.bc_steps // 4) == 0 or step == args.bc_steps:
            res = evaluate_deployment_policy(model, config, n_episodes=args.episodes, seed=100_000)
            row = {k: res.mean(k) for k in METRICS}
            print(f"| {seed} | {step} | {float(loss.detach()):.4f} | "
                  + " | ".join(f"{row[k]:.3f}" for k in METRICS) + f" | {time.process_time() - cpu0:.0f} |", flush=True)
    for key in METRICS:
        final[key].append(row[key])


def q_filter_share(seed: int, config: AeBSConfig, args: argparse.Namespace) -> float:
    model = build_model("vdn", config, {"demonstration_steps": args.demo_steps}, seed=seed, n_envs=4)
    model.learn(args.q_filter_after)
    passed = []
    with th.no_grad():
        for _ in range(4):
            demo = model.demo_buffer.sample(256)
            own = model.actor(demo.observations)
            better = model.critic.q_tot(demo.observations, demo.actions) > model.critic.q_tot(demo.observations, own)
            passed.append(float(better.float().mean()))
    share = float(np.mean(passed))
    print(f"| {seed} | {args.q_filter_after} | {share:.3f} |", flush=True)
    return share


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--demo-steps", type=int, default=20_000)
    parser.add_argument("--bc-steps", type=int, default=8_000)
    parser.add_argument("--q-filter-after", type=int, default=0, metavar="N",
                        help="measure the Q-filter's pass share after N env steps of reinforcement instead")
    parser.add_argument("--obs-mode", default="local", choices=("local", "paper"))
    parser.add_argument("--site-hint", default="none", choices=("none", "kmeans_snapped"),
                        help="AeBSConfig.site_hint: the agents observe the offset to their heuristic site")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)
    config = AeBSConfig(obs_mode=args.obs_mode, site_hint=args.site_hint)
    if args.q_filter_after > 0:
        print("| seed | env steps of reinforcement | share of demonstrations the Q-filter passes |")
        print("|---|---|---|")
        summarize({"q_filter_share": [q_filter_share(seed, config, args) for seed in args.seeds]})
        return
    final: dict[str, list[float]] = {key: [] for key in METRICS}
    print("| seed | BC steps | BC loss | " + " | ".join(METRICS.values()) + " | CPU s |")
    print("|---|---|---|" + "---|" * len(METRICS) + "---|")
    for seed in args.seeds:
        clone(seed, config, args, final)
    summarize(final)


if __name__ == "__main__":
    main()
