"""Paired differences of trained runs from the references on the same evaluation episodes.

For each ``compare`` output folder and each algorithm in it: per seed, the mean over the evaluation episodes of the
run's deployment EE minus a reference's on the same episode, then the mean ± 95% t-interval of those over the seeds.
The references are k-means snapped and its best restart by the objective (from the folder's stored
``references/``; "–" where a file predates the latter) and, for runs with residual actions
(``hint_residual_m`` > 0), the zero residual: every action zero, flown with ``evaluate_deployment_policy`` on the same
reset seeds (the learner's untrained start, the teacher's layout). Pairing removes the episode-to-episode spread that
the unpaired intervals carry (docs/ALGORITHMS.md, issue 21). Runs evaluated on held-out layouts (``compare
--eval-layouts held-out``: ``evaluation_held_out.json``) get one more row per held-out distribution, against the
references stored for those layouts and the zero residual flown on them.

    python benchmarks/paired_references.py docs/results/compare-quick-hint-residual25-warmup-vdn
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from env import AeBSConfig
from env.evaluation import evaluate_deployment_policy
from env.evaluation.held_out import held_out_config
from env.evaluation.statistics import mean_confidence_interval


def zero_residual_ee(config: AeBSConfig, seeds: list[int]) -> np.ndarray:
    """Deployment EE (Mbit/J) per episode of the all-zero policy on consecutive reset seeds from ``seeds[0]``."""
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"the reference episodes must have consecutive reset seeds, got {seeds}")
    result = evaluate_deployment_policy(lambda obs, env: np.zeros(env.action_space.shape, dtype=np.float32), config,
                                        n_episodes=len(seeds), seed=seeds[0])
    return np.asarray(result.deployment_ee_mbit_per_j)


def paired_row(label: str, runs_ee: list[np.ndarray], refs: dict, config: AeBSConfig) -> str:
    """One table row: ``runs_ee`` (per seed, the deployment EE per episode) against the stored references ``refs``
    of the same episodes and, under residual actions, the zero residual flown in ``config`` on them."""
    snapped = np.asarray(refs["kmeans_snapped_ee_mbit_per_j"])
    # absent from the reference files written before the best restart was a reference
    best = np.asarray(refs["kmeans_snapped_best_ee_mbit_per_j"]) if "kmeans_snapped_best_ee_mbit_per_j" in refs \
        else None
    zero = zero_residual_ee(config, refs["seeds"]) if config.hint_residual_m > 0 else None
    references = (snapped, best, zero)
    differences: list[list[float]] = [[], [], []]
    for ee in runs_ee:
        if ee.shape != snapped.shape:
            raise SystemExit(f"{label}: {ee.size} evaluation episodes against {snapped.size} references")
        for reference, values in zip(references, differences, strict=True):
            if reference is not None:
                values.append(float(np.mean(ee - reference)))
    cells = []
    for values in differences:
        if len(values) < 2:
            cells.append("–")
            continue
        summary = mean_confidence_interval(np.asarray(values))
        cells.append(f"{summary.mean:+.3f} ± {summary.half_width:.3f}")
    means = [f"{r.mean():.3f}" if r is not None else "–" for r in references]
    return f"| {label} | {len(runs_ee)} | {' | '.join(means)} | {' | '.join(cells)} |"


def paired_rows(folder: Path) -> list[str]:
    rows = []
    for setting in sorted((folder / "runs").iterdir()):
        stored = [json.loads(f.read_text()) for f in sorted((folder / "references" / setting.name).glob("*.json"))]
        for algo_dir in sorted(p for p in setting.iterdir() if p.is_dir()):
            metrics = [json.loads(f.read_text()) for f in sorted(algo_dir.glob("seed*/metrics.json"))]
            if not metrics:
                continue
            # a setting's folder can also hold the references of held-out layouts (a resampled uniform setting is
            # named as the held-out uniform one): take those of the runs' own evaluation episodes
            seeds = metrics[0]["evaluation"]["seeds"]
            refs = next((r for r in stored if r["seeds"] == seeds), None)
            if refs is None:
                raise SystemExit(f"{folder}: no stored references for {setting.name} on reset seeds {seeds}")
            config = AeBSConfig.from_dict(metrics[0]["config"])
            label = f"{metrics[0]['algo']} ({folder.name})"
            rows.append(paired_row(label, [np.asarray(m["evaluation"]["deployment_ee_mbit_per_j"]) for m in metrics],
                                   refs, config))
            held = [json.loads(f.read_text())["held_out"] for f in sorted(algo_dir.glob("seed*/evaluation_held_out.json"))]
            for distribution in held[0] if held else ():
                # the references file is named as written; the folder may have moved since (e.g. into docs/)
                name = Path(held[0][distribution]["references_file"])
                ref_path = folder / "references" / name.parent.name / name.name
                rows.append(paired_row(
                    f"{label}, held-out {distribution}",
                    [np.asarray(h[distribution]["evaluation"]["deployment_ee_mbit_per_j"]) for h in held],
                    json.loads(ref_path.read_text()), held_out_config(config, distribution)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+", metavar="DIR", help="compare output folders")
    args = parser.parse_args()
    for folder in args.folders:
        if not (folder / "runs").is_dir():
            parser.error(f"{folder} is not a compare output folder (no runs/ in it)")
    print("deployment EE (Mbit/J), per seed the mean over the evaluation episodes of the difference on each episode; "
          "mean ± 95% t-interval over seeds")
    print("| algorithm (folder) | seeds | k-means snapped | its best restart | zero residual | run − k-means snapped "
          "| run − best restart | run − zero residual |")
    print("|---|---|---|---|---|---|---|---|")
    for folder in args.folders:
        for row in paired_rows(folder):
            print(row)


if __name__ == "__main__":
    main()
