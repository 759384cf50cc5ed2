"""Does a learned deployment policy generalise to UE layouts it never saw, and how fast is it trained on many copies?

For each training seed: ``build_model(algo, config, n_envs=...)`` on resampled layouts (the default preset with
``--set`` overrides), trained for ``--steps`` environment steps in all (all copies together); every ``--curve-every``
steps it is scored on ``--curve-episodes`` episodes of the training distribution (regular evaluation seeds 100000..),
so the table can say when the normalised score (EE - EE_random) / (EE_kmeans - EE_random) first reached 1.0
(training wall time, evaluations excluded). At the end it is scored on ``--episodes`` episodes of

* the training distribution (``--train-distribution``, resampled per episode, or with ``--fixed-layout`` the one
  layout of the default configuration; seeds 100000..),
* held-out uniform and held-out hotspot layouts (:func:`env.evaluation.evaluate_held_out`, seeds 9,000,000..),

each with its deployment EE and what its users get (coverage at ``min_rate_bps``, Jain's index and the
5th-percentile UE rate of the final layouts), and the wall time to deploy (the policy's decisions over one episode)
is set against computing the k-means layout (every episode) and the optimized layout (``--optimizer-episodes``
episodes of each set, budget 8).

Means over seeds with a 95 % t-interval. One torch thread. Usage::

    nice -n 5 python benchmarks/generalization.py --algo vdn --seeds 0 1 2 3 4 --steps 30000 --n-envs 16 \\
        --set gradient_steps=4
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch as th
from learning_diagnostics import edge_fraction  # benchmarks/ is the script's own folder, first on sys.path
from stable_baselines3.common.callbacks import BaseCallback

from env import AeBSConfig
from env import references as refs
from env.evaluation import (
    evaluate_deployment_policy,
    evaluate_held_out,
    held_out_config,
    mean_confidence_interval,
    reference_scores,
    score_deployment,
)
from experiments.algorithms import build_model, resolve_preset
from sb3_hcmix.presets import merge_hyperparams

TRAIN_EVAL_SEED = 100_000


class ScoreCurve(BaseCallback):
    """Normalised score on the training distribution every ``every`` env steps; training wall time excludes it."""

    def __init__(self, config: AeBSConfig, every: int, episodes: int) -> None:
        super().__init__()
        self.config, self.every, self.episodes = config, every, episodes
        self.refs = reference_scores(config, seed=TRAIN_EVAL_SEED, n_episodes=episodes, n_random_layouts=500,
                                     optimizer_starts=None)
        self.points: list[tuple[int, float, float]] = []  # (env steps, training wall s, score)
        self._next = every
        self._eval_s = 0.0
        self._start = 0.0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            t0 = time.perf_counter()
            res = evaluate_deployment_policy(self.model, self.config, n_episodes=self.episodes, seed=TRAIN_EVAL_SEED)
            score = float(np.mean(score_deployment(res, self.refs).normalized_score))
            self._eval_s += time.perf_counter() - t0
            self.points.append((self.num_timesteps, time.perf_counter() - self._start - self._eval_s, score))
        return True


def parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = json.loads(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", default="vdn")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=30_000, help="environment steps of training, all copies")
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=JSON", help="preset overrides")
    parser.add_argument("--config", nargs="*", default=[], metavar="KEY=JSON",
                        help="AeBSConfig overrides (e.g. sensing_range_m=2000), for training and every evaluation")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--curve-every", type=int, default=5_000)
    parser.add_argument("--curve-episodes", type=int, default=5)
    parser.add_argument("--optimizer-episodes", type=int, default=2)
    parser.add_argument("--train-distribution", choices=("uniform", "hotspots"), default="uniform",
                        help="UE distribution of the training layouts (default uniform)")
    parser.add_argument("--fixed-layout", action="store_true",
                        help="train on the one layout of ue_seed 0 (the default configuration) instead of resampling")
    parser.add_argument("--json", default=None, help="write the per-seed numbers here")
    args = parser.parse_args()
    th.set_num_threads(1)
    config = AeBSConfig(resample_ues=not args.fixed_layout, ue_distribution=args.train_distribution,
                        **parse_set(args.config))
    hp = merge_hyperparams(resolve_preset(args.algo), parse_set(args.set))
    print(f"# {args.algo}, {args.steps} env steps, n_envs {args.n_envs}, preset default + {parse_set(args.set)}, "
          f"resample_ues={config.resample_ues}, ue_distribution={config.ue_distribution}, config overrides "
          f"{parse_set(args.config)}, seeds {args.seeds}",
          flush=True)
    training = f"training ({config.ue_distribution}, {'fixed layout' if args.fixed_layout else 'resampled'})"
    sets = {training: None, "held-out uniform": "uniform", "held-out hotspots": "hotspots"}
    rows: dict[str, list[float]] = {name: [] for name in sets}
    inference: list[float] = []
    first_hit: list[float | None] = []
    per_seed = []
    for seed in args.seeds:
        model = build_model(args.algo, config, hp, seed=seed, n_envs=args.n_envs, device="cpu")
        curve = ScoreCurve(config, args.curve_every, args.curve_episodes)
        t0, c0 = time.perf_counter(), time.process_time()
        model.learn(args.steps, callback=curve)
        wall, cpu = time.perf_counter() - t0 - curve._eval_s, time.process_time() - c0
        hit = next((p[1] for p in curve.points if p[2] >= 1.0), None)
        first_hit.append(hit)
        res = evaluate_deployment_policy(model, config, n_episodes=args.episodes, seed=TRAIN_EVAL_SEED)
        ref = reference_scores(config, seed=TRAIN_EVAL_SEED, n_episodes=args.episodes, optimizer_starts=None)
        scores = {training: float(np.mean(score_deployment(res, ref).normalized_score))}
        held = evaluate_held_out(model, config, n_episodes=args.episodes, optimizer_starts=None)
        scores["held-out uniform"] = float(np.mean(held["uniform"].scores.normalized_score))
        scores["held-out hotspots"] = float(np.mean(held["hotspots"].scores.normalized_score))
        coverage = layout_coverage(held["hotspots"].result, held_out_config(config, "hotspots"))
        # the collapse of docs/ALGORITHMS.md ("Learners that do not collapse"): actors at their bounds park the
        # AeBSs on the area's edge (within 1 m of it)
        edge = {dist: edge_fraction(held[dist].result.final_layouts, config) for dist in ("uniform", "hotspots")}
        # what the users of the final layouts get (issue 20): the same per-user metrics as every other table
        users = {name: user_metrics(r) for name, r in
                 ((training, res), *((f"held-out {d}", held[d].result) for d in ("uniform", "hotspots")))}
        for name, value in scores.items():
            rows[name].append(value)
        inference.append(float(np.mean(np.concatenate([res.inference_wall_s] +
                                                      [h.result.inference_wall_s for h in held.values()]))))
        per_seed.append({"seed": seed, "train_wall_s": wall, "train_cpu_s": cpu, "scores": scores,
                         "curve": curve.points, "first_score_1_wall_s": hit, "updates": model._n_updates,
                         "hotspot_coverage": coverage, "edge_frac": edge, "users": users})
        print(f"seed {seed}: train {wall:.0f} s wall ({cpu:.0f} s CPU), {model._n_updates} gradient steps, "
              f"scores {json.dumps({k: round(v, 3) for k, v in scores.items()})}, curve "
              f"{[(p[0], round(p[1]), round(p[2], 2)) for p in curve.points]}", flush=True)
        print(f"  held-out hotspots, where the AeBSs end: {json.dumps(coverage)}; AeBSs at the edge {json.dumps(edge)}",
              flush=True)
        print(f"  users: {json.dumps(users)}", flush=True)

    print("\n| layouts | normalized score (mean ± 95% CI over seeds) | per seed | AeBSs at the edge (mean, max) | "
          "EE (Mbit/J) | coverage (%) | Jain's index | 5th pct rate (Mbit/s) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, values in rows.items():
        s = mean_confidence_interval(values)
        dist = sets[name]
        at_edge = [p["edge_frac"][dist] for p in per_seed] if dist else []
        edge_cell = f"{np.mean(at_edge):.0%}, {np.max(at_edge):.0%}" if at_edge else "-"
        user_cells = []
        for key, scale, fmt in USER_COLUMNS:
            u = mean_confidence_interval([p["users"][name][key] * scale for p in per_seed])
            user_cells.append(f"{u.mean:{fmt}} ± {u.half_width:{fmt}}")
        print(f"| {name} | {s.mean:.2f} ± {s.half_width:.2f} | {', '.join(f'{v:.2f}' for v in values)} | {edge_cell} | "
              + " | ".join(user_cells) + " |")
    hits = [h for h in first_hit if h is not None]
    print(f"\nnormalized score >= 1.0 on the training distribution ({args.curve_episodes} episodes) first reached "
          f"by {len(hits)}/{len(first_hit)} seeds" + (f", after {np.median(hits):.0f} s training wall time (median)"
                                                     if hits else ""))
    # deployment cost on the same layouts: policy inference against computing the reference layouts
    kmeans_s = []
    opt_s = []
    for dist in ("uniform", "hotspots"):
        held = held_out_config(config, dist)
        for k in range(args.optimizer_episodes):
            ue, tx = _episode_state(held, 9_000_000 + k)
            t0 = time.perf_counter()
            refs.kmeans_layout(ue, held, 0)
            kmeans_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            refs.optimize_layout(ue, tx, held, 0, n_starts=8)
            opt_s.append(time.perf_counter() - t0)
    line = (f"\nwall time to deploy on one layout: policy inference over a {config.max_steps}-step episode "
            f"{np.mean(inference) * 1e3:.1f} ms (mean)")
    if opt_s:  # --optimizer-episodes 0: not measured
        line += (f"; k-means layout {np.mean(kmeans_s) * 1e3:.0f} ms; optimized layout (budget 8) "
                 f"{np.mean(opt_s):.1f} s ({len(opt_s)} layouts)")
    print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "per_seed": per_seed, "inference_s": inference, "kmeans_s": kmeans_s,
                       "optimizer_s": opt_s}, fh, indent=1)


#: (key of :func:`user_metrics`, scale, format) of the table's per-user columns.
USER_COLUMNS = (("ee_mbit_per_j", 1.0, ".2f"), ("coverage", 100.0, ".1f"), ("jain_index", 1.0, ".2f"),
                ("p5_rate_mbps", 1.0, ".1f"))


def user_metrics(result) -> dict[str, float]:
    """Deployment EE and what the users of the final layouts get, averaged over the episodes of ``result``."""
    return {"ee_mbit_per_j": float(np.mean(result.deployment_ee_mbit_per_j)),
            "coverage": float(np.mean(result.deployment_coverage)),
            "jain_index": float(np.mean(result.deployment_jain_index)),
            "median_rate_mbps": float(np.mean(result.deployment_median_rate_mbps)),
            "p5_rate_mbps": float(np.mean(result.deployment_p5_rate_mbps))}


def layout_coverage(result, config: AeBSConfig, idle_radius_m: float = 200.0) -> dict[str, dict[str, float]]:
    """Where the AeBSs end against where the UEs are, for the policy's final layouts, the initial (random) ones and
    the k-means layouts of the same episodes: the mean horizontal distance from a UE to its nearest AeBS (m) and the
    share of AeBSs with no UE within ``idle_radius_m``."""
    def stats(layouts: list[np.ndarray]) -> dict[str, float]:
        near, idle = [], []
        for aebs, ue in zip(layouts, result.ue_xy):
            d = np.linalg.norm(ue[:, None, :] - aebs[None, :, :], axis=-1)  # (U, M)
            near.append(d.min(axis=1).mean())
            idle.append((d.min(axis=0) > idle_radius_m).mean())
        return {"ue_to_nearest_aebs_m": round(float(np.mean(near)), 1), "idle_aebs_frac": round(float(np.mean(idle)), 3)}

    kmeans = [refs.kmeans_layout(ue, config, 0) for ue in result.ue_xy]
    return {"policy": stats(list(result.final_layouts)), "initial": stats(list(result.initial_layouts)),
            "k-means": stats(kmeans)}


def _episode_state(config: AeBSConfig, seed: int):
    from env.evaluation import _episode_state as state

    return state(config, seed)


if __name__ == "__main__":
    main()
