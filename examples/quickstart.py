"""Quickstart: build the multi-AeBS env, train HCMIX-DDPG briefly, evaluate it against the reference layouts.

    python examples/quickstart.py            # ~1-2 minutes on one core
    python examples/quickstart.py --steps 20000

The command-line equivalent (with a run directory, resumable): ``sb3-hcmix train --algo hcmix --out runs/hcmix``
then ``sb3-hcmix evaluate runs/hcmix``.
"""

from __future__ import annotations

import argparse
import time

from env import AeBSConfig, MultiAeBSJointEnv
from env.evaluation import evaluate_deployment_policy, reference_scores, score_deployment
from experiments.algorithms import build_model, resolve_preset
from sb3_hcmix.utils import set_torch_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="environment steps of training (default 3000)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    set_torch_threads(1)  # small networks: one thread is ~10x faster than two on a 2-core machine

    # A smaller scenario than the paper's default (M = 10, 100 UEs) so that a short run shows learning.
    config = AeBSConfig(scenario="urban", n_aebs=5, n_ues=50, max_steps=30)
    env = MultiAeBSJointEnv(config)
    obs, info = env.reset(seed=0)
    print(f"env: {config.n_aebs} AeBSs, {config.n_ues} UEs, {config.scenario}; joint observation {obs.shape}, "
          f"action {env.action_space.shape}; initial EE {info['ee_mbit_per_j']:.3f} Mbit/J")

    model = build_model("hcmix", config, resolve_preset("hcmix"), seed=args.seed, device="cpu")
    t0 = time.perf_counter()
    model.learn(args.steps)
    print(f"trained HCMIX-DDPG for {args.steps} steps in {time.perf_counter() - t0:.0f} s")

    # docs/MODEL.md §9: deterministic actions on 10 fixed episodes; references on the same UEs and transmit powers.
    result = evaluate_deployment_policy(model, config, n_episodes=10, seed=100_000)
    refs = reference_scores(config, seed=100_000, n_episodes=10, n_random_layouts=200, optimizer_starts=1)
    scores = score_deployment(result, refs).summary()
    summary = result.summary()
    print(f"deployment EE  {summary['deployment_ee_mbit_per_j']} Mbit/J")
    print(f"episode EE     {summary['episode_ee_mbit_per_j']} Mbit/J")
    print(f"capacity       {summary['episode_capacity_mbps']} Mbit/s")
    print(f"energy         {summary['episode_power_w']} J per 1-s step")
    print(f"references     random {refs.random_ee_mbit_per_j.mean():.3f}, k-means {refs.kmeans_ee_mbit_per_j.mean():.3f}, "
          f"optimized {refs.optimized_ee_mbit_per_j.mean():.3f} Mbit/J")
    print(f"normalised score (0 = random, 1 = k-means): {scores['normalized_score']}")
    print(f"fraction of the optimized layout: {scores['fraction_of_optimized']}")


if __name__ == "__main__":
    main()
