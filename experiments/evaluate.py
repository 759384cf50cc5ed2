"""``sb3-hcmix evaluate DIR``: a trained run against the three references, on the same episodes (docs/MODEL.md §9).

The references of a (config, evaluation seeds, budget) are cached on disk as a reference file
(:class:`~experiments.specs.ReferenceSpec`): under the sweep's root when DIR is a run of a
``compare`` / ``reproduce`` output (shared with the table), else under ``DIR/references/``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from env import AeBSConfig
from env.evaluation import (
    HELD_OUT_DISTRIBUTIONS,
    HELD_OUT_SEED,
    evaluate_deployment_policy,
    fraction_of_optimized,
    held_out_config,
    mean_confidence_interval,
    normalized_score,
)
from env.references import OPTIMIZER_TIME_LIMIT_S
from experiments.algorithms import DISPLAY_NAMES, load_model
from experiments.reference_jobs import execute_reference, optimizer_safety_net_note
from experiments.rundir import evaluation_payload, is_done, read_json, write_json_atomic
from experiments.specs import EvalSettings, ReferenceSettings, ReferenceSpec, TrainSpec
from experiments.tables import fmt

_ROWS = (
    ("deployment_ee_mbit_per_j", "Deployment EE (hover, final layout)", "Mbit/J", "{:.3f}"),
    ("deployment_objective_mbit_per_j", "Deployment objective (config.objective)", "Mbit/J", "{:.3f}"),
    ("deployment_coverage", "Coverage (UEs at or above the minimum rate)", "", "{:.1%}"),
    ("deployment_jain_index", "Jain's index of the UE rates", "", "{:.2f}"),
    ("deployment_median_rate_mbps", "Median UE rate", "Mbit/s", "{:.1f}"),
    ("deployment_p5_rate_mbps", "5th-percentile UE rate", "Mbit/s", "{:.1f}"),
    ("episode_ee_mbit_per_j", "Episode EE (with flight)", "Mbit/J", "{:.3f}"),
    ("episode_capacity_mbps", "Capacity, episode mean", "Mbit/s", "{:,.0f}"),
    ("final_capacity_mbps", "Capacity, final step", "Mbit/s", "{:,.0f}"),
    ("episode_power_w", "Energy, episode mean", "J/step", "{:,.0f}"),
    ("final_power_w", "Energy, final step", "J/step", "{:,.0f}"),
    ("collisions", "Collisions per episode", "", "{:.1f}"),
)
#: The energy-aware heuristic references (``env.evaluation.energy_aware_policy``): key, label.
_HEURISTIC_ROWS = (
    ("heuristic_kmeans_episode_ee_mbit_per_j", "Energy-aware flight to k-means: episode EE (reference)"),
    ("heuristic_kmeans_deployment_ee_mbit_per_j", "Energy-aware flight to k-means: deployment EE (reference)"),
    ("heuristic_kmeans_snapped_episode_ee_mbit_per_j", "Energy-aware flight to k-means snapped: episode EE (reference)"),
    ("heuristic_kmeans_snapped_deployment_ee_mbit_per_j",
     "Energy-aware flight to k-means snapped: deployment EE (reference)"),
    ("heuristic_optimized_episode_ee_mbit_per_j", "Energy-aware flight to optimized: episode EE (reference)"),
    ("heuristic_optimized_deployment_ee_mbit_per_j", "Energy-aware flight to optimized: deployment EE (reference)"),
)
#: What the reference layouts give their users: key, label, unit, format.
_REFERENCE_PER_USER_ROWS = tuple(
    (f"{ref}_{suffix}", f"{label}: {what} (reference)", unit, pattern)
    for ref, label in (("kmeans", "k-means"), ("kmeans_snapped", "k-means snapped"),
                       ("kmeans_snapped_best", "k-means snapped, best restart"), ("optimized", "Optimized"))
    for suffix, what, unit, pattern in (("coverage", "coverage", "", "{:.1%}"),
                                        ("p5_rate_mbps", "5th-percentile UE rate", "Mbit/s", "{:.1f}"),
                                        ("objective_mbit_per_j", "objective", "Mbit/J", "{:.3f}"))
)


def _root_of(run_dir: Path, spec: TrainSpec) -> Path:
    """The sweep root if ``run_dir`` sits at its key inside one (so the references cache is shared), else DIR."""
    parts = Path(spec.key).parts
    resolved = run_dir.resolve()
    if len(resolved.parts) > len(parts) and resolved.parts[-len(parts):] == parts:
        return Path(*resolved.parts[: -len(parts)])
    return run_dir


#: What ``--eval-layouts`` accepts: the run's own UE layouts, or layouts it never saw (both distributions).
EVAL_LAYOUTS = ("training", "held-out")


def evaluate_run_dir(
    run_dir: str | Path,
    *,
    episodes: int | None = None,
    eval_seed: int | None = None,
    n_random_layouts: int = 500,
    optimizer_starts: int | None = 8,
    optimizer_time_limit_s: float | None = OPTIMIZER_TIME_LIMIT_S,
    progress: bool | None = None,
    eval_layouts: str = "training",
) -> dict[str, Any]:
    """Evaluate the model of a finished run directory with its references; write and return ``evaluation.json``.

    ``progress``: a bar over the reference episodes while they are computed (``None``: on a terminal only; a
    cached reference file is read at once).

    ``eval_layouts="held-out"``: instead of the run's own UE layouts, the held-out ones of each distribution
    (:func:`env.evaluation.held_out_config`, reset seeds from ``eval_seed`` or
    :data:`env.evaluation.HELD_OUT_SEED`, a fresh layout per episode); written to
    ``evaluation_held_out.json`` (``evaluation.json`` is left as it is) and returned as ``{"held_out": {dist: doc}}``.

    Raises:
        FileNotFoundError: if ``run_dir`` is not a finished run directory.
        ValueError: on an unknown ``eval_layouts``, or held-out layouts for a model whose state has no UE histogram.
    """
    run_dir = Path(run_dir)
    if eval_layouts not in EVAL_LAYOUTS:
        raise ValueError(f"eval_layouts must be one of {list(EVAL_LAYOUTS)}, got {eval_layouts!r}")
    if not is_done(run_dir):
        raise FileNotFoundError(f"{run_dir} is not a finished run directory (no valid done.json / metrics.json)")
    spec = TrainSpec.from_dict(read_json(run_dir / "spec.json"))
    n = episodes if episodes is not None else spec.eval.n_episodes
    settings = dict(n_random_layouts=n_random_layouts, optimizer_starts=optimizer_starts,
                    optimizer_time_limit_s=optimizer_time_limit_s, progress=progress)
    if eval_layouts == "training":
        seed = eval_seed if eval_seed is not None else spec.eval.seed
        doc = _evaluate_on(run_dir, spec, spec.aebs_config(), n, seed, **settings)
        write_json_atomic(run_dir / "evaluation.json", doc)
        doc["summary"] = read_json(run_dir / "evaluation.json")["summary"]  # JSON form (NaN -> None) for printing
        return doc
    seed = eval_seed if eval_seed is not None else HELD_OUT_SEED
    configs = {d: held_out_config(spec.aebs_config(), d) for d in HELD_OUT_DISTRIBUTIONS}  # raises before work
    docs = {d: _evaluate_on(run_dir, spec, c, n, seed, **settings) for d, c in configs.items()}
    for d, doc in docs.items():
        doc["summary"]["layouts"] = f"held-out {d}"
    write_json_atomic(run_dir / "evaluation_held_out.json", {"held_out": docs})
    stored = read_json(run_dir / "evaluation_held_out.json")["held_out"]
    for d, doc in docs.items():
        doc["summary"] = stored[d]["summary"]
    return {"held_out": docs}


def _evaluate_on(run_dir: Path, spec: TrainSpec, cfg: AeBSConfig, n: int, seed: int, *, n_random_layouts: int,
                 optimizer_starts: int | None, optimizer_time_limit_s: float | None,
                 progress: bool | None) -> dict[str, Any]:
    """The evaluation document of the run's model on ``n`` episodes of ``cfg`` from reset seed ``seed``."""
    model = load_model(spec.algo, str(run_dir / "model.zip"), device="cpu")
    result = evaluate_deployment_policy(model, cfg, n_episodes=n, seed=seed)
    ref_spec = ReferenceSpec(config=cfg.to_dict(), eval=EvalSettings(n_episodes=n, seed=seed),
                             references=ReferenceSettings(n_random_layouts=n_random_layouts,
                                                          optimizer_starts=optimizer_starts,
                                                          optimizer_time_limit_s=optimizer_time_limit_s))
    ref_path = _root_of(run_dir, spec) / ref_spec.key
    refs = execute_reference(ref_spec, ref_path, progress=progress)

    def arr(key: str) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in refs[key]], dtype=float)

    rnd, km, opt = arr("random_ee_mbit_per_j"), arr("kmeans_ee_mbit_per_j"), arr("optimized_ee_mbit_per_j")
    dep = result.deployment_ee_mbit_per_j
    frac, norm = fraction_of_optimized(dep, opt), normalized_score(dep, rnd, km)
    opt_objective = arr("optimized_objective_mbit_per_j") if "optimized_objective_mbit_per_j" in refs else np.full(n, np.nan)
    frac_objective = fraction_of_optimized(result.deployment_objective_mbit_per_j, opt_objective)
    summary: dict[str, Any] = {"algo": spec.algo, "name": DISPLAY_NAMES.get(spec.algo, spec.algo), "seed": spec.seed,
                               "n_episodes": n, "eval_seed": seed, "metrics": {}}
    for key, *_ in _ROWS:
        s = mean_confidence_interval(getattr(result, key))
        summary["metrics"][key] = {"mean": s.mean, "ci95": s.half_width}
    later = ("kmeans_snapped_ee_mbit_per_j", "kmeans_snapped_best_ee_mbit_per_j", *(key for key, _ in _HEURISTIC_ROWS),
             *(key for key, *_ in _REFERENCE_PER_USER_ROWS))
    for key, values in (("random_ee_mbit_per_j", rnd), ("kmeans_ee_mbit_per_j", km), ("optimized_ee_mbit_per_j", opt),
                        ("fraction_of_optimized", frac), ("normalized_score", norm),
                        ("fraction_of_optimized_objective", frac_objective),
                        # absent from a reference file written before these references existed: NaN ("-")
                        *((key, arr(key) if key in refs else np.full(n, np.nan)) for key in later)):
        if np.all(np.isfinite(values)):
            s = mean_confidence_interval(values)
            summary["metrics"][key] = {"mean": s.mean, "ci95": s.half_width}
        else:
            summary["metrics"][key] = {"mean": math.nan, "ci95": math.nan}
    summary["optimizer_safety_net"] = optimizer_safety_net_note([refs])
    # the wall time to deploy on these layouts: the policy's decisions over an episode against computing the layouts
    summary["deploy_wall_s"] = {"policy_episode": float(np.mean(result.inference_wall_s))}
    for name, key in (("kmeans_layout", "kmeans_wall_s"), ("optimized_layout", "optimizer_wall_s")):
        times = arr(key) if key in refs else np.full(1, np.nan)  # absent from reference files of earlier versions
        summary["deploy_wall_s"][name] = float(np.mean(times)) if np.all(np.isfinite(times)) else math.nan
    return {"summary": summary, "evaluation": evaluation_payload(result), "references_file": str(ref_path),
            "fraction_of_optimized": frac, "normalized_score": norm}


def print_evaluation(doc: dict[str, Any], file: Any = None) -> None:
    """Console table of :func:`evaluate_run_dir`."""
    from experiments.tables import plain_table

    file = file or sys.stdout
    if "held_out" in doc:  # one table per distribution of held-out layouts
        for part in doc["held_out"].values():
            print_evaluation(part, file)
        return
    s = summary = doc["summary"]
    m = summary["metrics"]

    def cell(key: str, pattern: str) -> str:
        v = m.get(key, {})
        mean, half = v.get("mean"), v.get("ci95")
        return fmt(math.nan if mean is None else mean, math.nan if half is None else half, pattern)

    body = [[label, cell(key, pattern), unit] for key, label, unit, pattern in _ROWS]
    body += [
        ["Random layout EE (reference)", cell("random_ee_mbit_per_j", "{:.3f}"), "Mbit/J"],
        ["k-means layout EE (reference)", cell("kmeans_ee_mbit_per_j", "{:.3f}"), "Mbit/J"],
        ["k-means snapped layout EE (reference)", cell("kmeans_snapped_ee_mbit_per_j", "{:.3f}"), "Mbit/J"],
        ["k-means snapped, best restart: layout EE (reference)", cell("kmeans_snapped_best_ee_mbit_per_j", "{:.3f}"),
         "Mbit/J"],
        ["Optimized layout EE (reference)", cell("optimized_ee_mbit_per_j", "{:.3f}"), "Mbit/J"],
        *([label, cell(key, "{:.3f}"), "Mbit/J"] for key, label in _HEURISTIC_ROWS),
        *([label, cell(key, pattern), unit] for key, label, unit, pattern in _REFERENCE_PER_USER_ROWS),
        ["Fraction of optimized", cell("fraction_of_optimized", "{:.1%}"), ""],
        ["Fraction of optimized objective", cell("fraction_of_optimized_objective", "{:.1%}"), ""],
        ["Normalised score (0 random, 1 k-means)", cell("normalized_score", "{:.2f}"), ""],
    ]
    deploy = summary.get("deploy_wall_s") or {}  # absent from evaluation.json of earlier versions
    for key, label in (("policy_episode", "Wall time to deploy: the policy, one episode"),
                       ("kmeans_layout", "Wall time to deploy: k-means layout"),
                       ("optimized_layout", "Wall time to deploy: optimized layout")):
        if key in deploy:
            value = deploy[key]
            body.append([label, "-" if value is None or not math.isfinite(value) else f"{value:.3g}", "s"])
    layouts = f" of {s['layouts']} layouts" if s.get("layouts") else ""
    title = (f"{s['name']} (seed {s['seed']}): {s['n_episodes']} deterministic episodes{layouts} from reset seed "
             f"{s['eval_seed']}")
    print(plain_table(["Metric", "Mean ± 95% CI", "Unit"], body, title, "references on the same UE layouts and "
                      "transmit powers"), file=file)
    if summary.get("optimizer_safety_net"):
        print(summary["optimizer_safety_net"], file=file)
