"""How well can the factored, decentralised actors copy the energy-aware heuristic? (issue 21, demonstrations)

Pure behaviour cloning, no reinforcement: a VDN-DDPG model's buffer is filled with ``--demo-steps`` env steps of the
energy-aware heuristic flying to the k-means-snapped sites (``demonstration_steps``, 4 copies), then its actors are
trained on the behaviour-cloning loss alone (``HCMIXDDPG.behaviour_cloning_loss``, no Q-filter) for ``--bc-steps``
minibatches of 256, and the deterministic policy is scored every quarter on the regular evaluation episodes (seeds
100000..). What the copy reaches bounds what demonstrations can give these actors: each agent sees its own local
observation, while the heuristic assigns the sites from every AeBS's position at once. One torch thread::

    python benchmarks/bc_ceiling.py --seeds 0 1 2 3 4 --bc-steps 4000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th

from env import AeBSConfig
from env.evaluation import evaluate_deployment_policy, mean_confidence_interval
from experiments.algorithms import build_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--demo-steps", type=int, default=20_000)
    parser.add_argument("--bc-steps", type=int, default=8_000)
    parser.add_argument("--obs-mode", default="local", choices=("local", "paper"))
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    th.set_num_threads(1)
    config = AeBSConfig(obs_mode=args.obs_mode)
    final: dict[str, list[float]] = {"deployment_ee_mbit_per_j": [], "deployment_coverage": [],
                                     "episode_ee_mbit_per_j": []}
    print("| seed | BC steps | BC loss | deployment EE (Mbit/J) | coverage | episode EE (Mbit/J) | CPU s |")
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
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
                row = {k: res.mean(k) for k in final}
                print(f"| {seed} | {step} | {float(loss.detach()):.4f} | {row['deployment_ee_mbit_per_j']:.3f} | "
                      f"{row['deployment_coverage']:.3f} | {row['episode_ee_mbit_per_j']:.3f} | "
                      f"{time.process_time() - cpu0:.0f} |", flush=True)
        for key in final:
            final[key].append(row[key])
    for key, values in final.items():
        summary = mean_confidence_interval(np.asarray(values))
        print(f"{key}: {summary.mean:.3f} ± {summary.half_width:.3f} over {summary.n} seed(s)")


if __name__ == "__main__":
    main()
