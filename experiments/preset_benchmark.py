"""Tuned vs other presets: train each (algo, preset) on several seeds and report deployment EE with 95 % CIs.

``python -m experiments.preset_benchmark --algos hcmix qmix ddpg --presets paper tuned --seeds 5 --timesteps 3000``

Every run trains ``build_model(algo, config, preset, seed=s)`` for ``timesteps`` environment steps and evaluates the
deployment EE (docs/MODEL.md §9: hover EE of the final layout, deterministic actions) on ``eval_episodes`` episodes reset
with seeds ``eval_seed .. eval_seed + eval_episodes - 1``; the per-seed mean is one sample of the 95 % t-interval.
Training seeds start at 100 and evaluation episodes at 0 by default, apart from the seeds the tuning studies used
(training 0, 1; evaluation 1,000,000+), so the comparison is on held-out seeds and episodes. The normalised score
(EE - EE_random) / (EE_kmeans - EE_random) uses the references of the same episodes.

Results go to a JSON-lines file, one line per finished run; rerunning the command skips the runs already there.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from env import AeBSConfig
from experiments.algorithms import ALGOS, DISPLAY_NAMES, resolve_preset


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one (algo, preset, seed); returns the JSON record."""
    import torch

    torch.set_num_threads(1)
    from env.evaluation import evaluate_deployment_policy
    from experiments.algorithms import build_model, to_sb3_units

    config = AeBSConfig.from_dict(job["config"])
    algo, preset, seed = job["algo"], job["preset"], job["seed"]
    hp = resolve_preset(algo, preset)
    steps, sb3_hp = to_sb3_units(algo, config, job["timesteps"], hp)
    start = time.perf_counter()
    record: dict[str, Any] = {"algo": algo, "preset": preset, "seed": seed, "timesteps": job["timesteps"],
                              "hyperparams": hp}
    try:
        model = build_model(algo, config, sb3_hp, seed=seed, device="cpu")
        model.learn(steps)
        train_s = time.perf_counter() - start
        res = evaluate_deployment_policy(model, config, n_episodes=job["eval_episodes"], seed=job["eval_seed"])
        record.update(
            deployment_ee=res.deployment_ee_mbit_per_j.tolist(),
            episode_ee=res.episode_ee_mbit_per_j.tolist(),
            mean_deployment_ee=float(np.mean(res.deployment_ee_mbit_per_j)),
            mean_episode_ee=float(np.mean(res.episode_ee_mbit_per_j)),
            train_s=train_s,
        )
    except (ValueError, RuntimeError) as exc:  # a diverged run (NaN actions) is a result too
        record.update(error=f"{type(exc).__name__}: {exc}", mean_deployment_ee=math.nan, mean_episode_ee=math.nan)
    record["wall_s"] = time.perf_counter() - start
    return record


def summarize(records: list[dict[str, Any]], config: AeBSConfig, eval_seed: int, eval_episodes: int,
              references: bool = True) -> list[dict[str, Any]]:
    """One row per (algo, preset): mean and 95 % CI over seeds of deployment EE, episode EE, normalised score."""
    from env.evaluation import mean_confidence_interval, normalized_score, reference_scores

    refs = None
    if references:
        refs = reference_scores(config, seed=eval_seed, n_episodes=eval_episodes, optimizer_starts=None)
    rows = []
    keys = sorted({(r["algo"], r["preset"]) for r in records}, key=lambda k: (ALGOS.index(k[0]), k[1]))
    for algo, preset in keys:
        runs = sorted((r for r in records if (r["algo"], r["preset"]) == (algo, preset)), key=lambda r: r["seed"])
        ok = [r for r in runs if "error" not in r]
        row: dict[str, Any] = {"algo": algo, "name": DISPLAY_NAMES.get(algo, algo), "preset": preset,
                               "n_seeds": len(runs), "n_failed": len(runs) - len(ok), "seeds": [r["seed"] for r in runs]}
        if ok:
            dep = mean_confidence_interval([r["mean_deployment_ee"] for r in ok])
            epi = mean_confidence_interval([r["mean_episode_ee"] for r in ok])
            row.update(deployment_ee=dep.mean, deployment_ee_ci=dep.half_width, episode_ee=epi.mean,
                       episode_ee_ci=epi.half_width, train_s=float(np.mean([r["train_s"] for r in ok])))
            if refs is not None:
                scores = [float(np.mean(normalized_score(r["deployment_ee"], refs.random_ee_mbit_per_j,
                                                         refs.kmeans_ee_mbit_per_j))) for r in ok]
                sc = mean_confidence_interval(scores)
                row.update(normalized_score=sc.mean, normalized_score_ci=sc.half_width)
        rows.append(row)
    if refs is not None:
        from env.evaluation import evaluate_deployment_policy, hover_policy

        hover = evaluate_deployment_policy(hover_policy, config, n_episodes=eval_episodes, seed=eval_seed)
        rows.append({"algo": "references", "random_ee": float(np.mean(refs.random_ee_mbit_per_j)),
                     "kmeans_ee": float(np.mean(refs.kmeans_ee_mbit_per_j)),
                     "hover_ee": float(np.mean(hover.deployment_ee_mbit_per_j))})
    return rows


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The summary rows as a Markdown table."""
    lines = ["| algorithm | preset | seeds | deployment EE (Mbit/J) | episode EE (Mbit/J) | normalised score | train s/run |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["algo"] == "references":
            continue
        if "deployment_ee" not in r:
            lines.append(f"| {r['name']} | {r['preset']} | {r['n_seeds']} | all runs failed | | | |")
            continue
        failed = f" ({r['n_failed']} failed)" if r["n_failed"] else ""
        score = (f"{r['normalized_score']:.2f} ± {r['normalized_score_ci']:.2f}" if "normalized_score" in r else "")
        lines.append(
            f"| {r['name']} | {r['preset']} | {r['n_seeds']}{failed} | {r['deployment_ee']:.3f} ± "
            f"{r['deployment_ee_ci']:.3f} | {r['episode_ee']:.3f} ± {r['episode_ee_ci']:.3f} | {score} | "
            f"{r['train_s']:.0f} |"
        )
    ref = next((r for r in rows if r["algo"] == "references"), None)
    if ref:
        lines.append("")
        lines.append(f"References on the same episodes: staying at the initial positions {ref['hover_ee']:.3f} "
                     f"Mbit/J, random layouts {ref['random_ee']:.3f} Mbit/J, k-means {ref['kmeans_ee']:.3f} Mbit/J "
                     "(normalised score 0 and 1).")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.preset_benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["hcmix", "qmix", "ddpg"], choices=list(ALGOS))
    parser.add_argument("--presets", nargs="+", default=["paper", "tuned"],
                        help="built-in presets (default, paper, tuned) or preset file paths")
    parser.add_argument("--seeds", type=int, default=5, help="training seeds per (algo, preset)")
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--timesteps", type=int, default=3000, help="environment steps of training per run")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--eval-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--results", default="runs/benchmark/results.jsonl", help="JSON-lines results (resumable)")
    parser.add_argument("--summary", default=None, help="write the summary rows (JSON) here")
    parser.add_argument("--markdown", default=None, help="write the Markdown table here")
    parser.add_argument("--no-references", action="store_true")
    parser.add_argument("--env-set", action="append", default=[], metavar="FIELD=VALUE",
                        help="AeBSConfig field (JSON value) instead of the default configuration; repeatable")
    args = parser.parse_args(argv)
    if args.seeds < 2 or args.workers < 1 or args.timesteps < 1 or args.eval_episodes < 1:
        parser.error("--seeds must be >= 2 (a CI needs them); --workers, --timesteps, --eval-episodes >= 1")
    from experiments.options import parse_assignments

    config = AeBSConfig.from_dict(parse_assignments(args.env_set))
    for algo in args.algos:
        for preset in args.presets:
            resolve_preset(algo, preset)  # fail now, not after an hour
    results = Path(args.results)
    results.parent.mkdir(parents=True, exist_ok=True)
    done = []
    if results.exists():
        done = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    base = {"config": config.to_dict(), "timesteps": args.timesteps, "eval_episodes": args.eval_episodes,
            "eval_seed": args.eval_seed}
    have = {(r["algo"], r["preset"], r["seed"], r["timesteps"]) for r in done}
    jobs = [{**base, "algo": a, "preset": p, "seed": s}
            for s in range(args.first_seed, args.first_seed + args.seeds) for a in args.algos for p in args.presets
            if (a, p, s, args.timesteps) not in have]
    print(f"{len(jobs)} runs to do ({len(have)} already in {results})", flush=True)
    start = time.time()
    if jobs:
        with mp.get_context("spawn").Pool(args.workers) as pool, results.open("a") as fh:
            for rec in pool.imap_unordered(run_one, jobs):
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                done.append(rec)
                print(f"[{time.time() - start:6.0f} s] {rec['algo']:>6} {rec['preset']:>6} seed {rec['seed']}: "
                      f"deployment EE {rec['mean_deployment_ee']:.3f} ({rec['wall_s']:.0f} s)"
                      f"{' ' + rec['error'] if 'error' in rec else ''}", flush=True)
    wanted = [r for r in done if r["algo"] in args.algos and r["preset"] in args.presets
              and r["timesteps"] == args.timesteps and args.first_seed <= r["seed"] < args.first_seed + args.seeds]
    rows = summarize(wanted, config, args.eval_seed, args.eval_episodes, references=not args.no_references)
    table = markdown_table(rows)
    print(table)
    if args.summary:
        Path(args.summary).write_text(json.dumps(rows, indent=2) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    print(f"wall time {time.time() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
