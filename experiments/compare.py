"""``sb3-hcmix compare``: train every algorithm on one configuration, evaluate, and answer "which deploys best?".

Outputs under ``out`` (default ``results/compare-<budget>``):

- ``runs/<setting>/<algo>-<hash>/seed<S>/``: one directory per run (model, metrics, config; see
  :mod:`experiments.rundir`), ``references/<setting>/<hash>.json``: the reference layouts;
- ``compare.csv`` / ``compare.json``: the table (per algorithm: mean and 95 % CI of deployment EE, episode EE,
  capacity, energy, fraction of the optimized layout, normalised score, training time; then the references);
- ``learning_curves.png``, ``deployment_ee.png`` (bars with the references as lines), ``deployment_maps.png``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments import plots, tables
from experiments.budgets import get_budget
from experiments.reference_jobs import optimizer_safety_net_note
from experiments.rundir import claim_output_dir, write_json_atomic
from experiments.sweeps import ExperimentOptions, Sweep, default_out, execute_sweep, plan_sweep, report_outcome


def build_compare_sweep(opts: ExperimentOptions) -> tuple[Sweep, dict[str, Any]]:
    """The jobs of ``compare`` and the settings they were built from (for the run record)."""
    budget = get_budget(opts.budget)
    n_envs = opts.n_envs if opts.n_envs is not None else budget.n_envs
    plan = plan_sweep(opts, budget.compare_algos, "seeds", "timesteps", default_preset=budget.compare_preset,
                      n_envs=n_envs)
    sweep = Sweep(name=f"compare-{plan.budget.name}")
    sweep.add_setting(plan.config, plan.algos, range(plan.n_seeds), plan.timesteps, plan.hyperparams, plan.source,
                      plan.eval, plan.references, n_envs=n_envs)
    info = {"budget": plan.budget.name, "algos": list(plan.algos), "seeds": plan.n_seeds, "timesteps": plan.timesteps,
            "hyperparams": plan.source, "config": plan.config, "eval": dataclasses.asdict(plan.eval),
            "references": dataclasses.asdict(plan.references), "n_envs": n_envs,
            "eval_layouts": opts.eval_layouts}
    return sweep, info


def run_compare(opts: ExperimentOptions, log: Callable[[str], None] | None = None) -> int:
    """The ``compare`` command; returns the exit status (0: all runs finished, 1: some failed)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    t0 = time.perf_counter()
    sweep, info = build_compare_sweep(opts)
    out = Path(opts.out) if opts.out else default_out("compare", info["budget"])
    claim_output_dir(out)  # refuses a folder that is not an output of ours, before any work
    log(f"compare: {len(info['algos'])} algorithms x {info['seeds']} seed(s) x {info['timesteps']} env steps on "
        f"{tables.describe_config(info['config'])}; output in {out}")
    report, results = execute_sweep(sweep, opts, out, log)
    note = optimizer_safety_net_note(results[r.key] for r in sweep.references.values() if r.key in results)
    if note:
        log(note)

    rows, ref_rows = tables.aggregate(sweep.train, sweep.references, results)
    title = f"compare --budget {info['budget']}: {tables.describe_config(info['config'])}"
    tables.print_table(rows, ref_rows, title)
    answer = tables.headline(rows, ref_rows)
    print(answer)
    held_out_paths = []
    if opts.eval_layouts == "held-out":
        held_out_paths = compare_held_out(sweep, results, out, optimizer=opts.optimizer, progress=opts.progress)
    wall = time.perf_counter() - t0
    extra = {"headline": answer, "settings": info, "wall_s": wall, "optimizer_safety_net": note,
             "failures": [{"key": k, "error": e} for k, e in report.failures]}
    paths = tables.write_results(out, "compare", rows, ref_rows, extra)
    paths += make_compare_plots(sweep, results, rows, ref_rows, out) + held_out_paths
    write_json_atomic(out / "run_info.json", {"command": "compare", **extra, "ran": report.ran,
                                              "skipped": report.skipped, "total": report.total})
    return report_outcome(paths, wall, report)


def compare_held_out(sweep: Sweep, results: Mapping[str, Any], out: Path, *, optimizer: bool,
                     progress: bool | None) -> list[Path]:
    """Every finished run of the sweep on held-out uniform and hotspot layouts (``evaluate --eval-layouts
    held-out``, the runs' number of evaluation episodes): per algorithm the normalised score (mean and 95 % CI over
    seeds of the per-seed means) and the wall time to deploy against k-means and the optimizer on the same layouts.
    Prints the table and writes ``compare_held_out.json``."""
    from env.evaluation import HELD_OUT_DISTRIBUTIONS, mean_confidence_interval
    from experiments.algorithms import display_name
    from experiments.evaluate import evaluate_run_dir
    from experiments.tables import fmt, plain_table

    per_algo: dict[str, dict[str, list[float]]] = {}
    deploy: dict[str, list[float]] = {"policy_episode": [], "kmeans_layout": [], "optimized_layout": []}
    for spec in sweep.train:
        if spec.key not in results:
            continue
        doc = evaluate_run_dir(out / spec.key, eval_layouts="held-out", episodes=spec.eval.n_episodes,
                               optimizer_starts=8 if optimizer else None, progress=progress)["held_out"]
        scores = per_algo.setdefault(spec.algo, {d: [] for d in HELD_OUT_DISTRIBUTIONS})
        for d, part in doc.items():
            scores[d].append(part["summary"]["metrics"]["normalized_score"]["mean"])
            for key, value in part["summary"]["deploy_wall_s"].items():
                if value is not None:
                    deploy[key].append(value)

    def cell(values: list[float]) -> str:
        if not values or any(v is None for v in values):
            return "-"
        s = mean_confidence_interval(values)
        return fmt(s.mean, s.half_width, "{:.2f}")

    body = [[display_name(a), *(cell(s[d]) for d in HELD_OUT_DISTRIBUTIONS), str(len(s[HELD_OUT_DISTRIBUTIONS[0]]))]
            for a, s in per_algo.items()]
    print(plain_table(["Algorithm", *(f"held-out {d}: normalised score" for d in HELD_OUT_DISTRIBUTIONS), "seeds"],
                      body, "held-out UE layouts (never seen in training; seeds from 9000000)",
                      "0 = random layouts, 1 = k-means, on the same layouts; mean ± 95% CI over seeds"))
    times = {k: (sum(v) / len(v) if v else None) for k, v in deploy.items()}
    labels = {"policy_episode": "the policy (its decisions over one episode)", "kmeans_layout": "the k-means layout",
              "optimized_layout": "the optimized layout"}
    print("wall time to deploy on one layout (mean over runs and episodes): "
          + ", ".join(f"{labels[k]} {v:.3g} s" for k, v in times.items() if v is not None))
    path = out / "compare_held_out.json"
    write_json_atomic(path, {"normalized_score": per_algo, "deploy_wall_s": times})
    return [path]


def make_compare_plots(sweep: Sweep, results: Mapping[str, dict[str, Any]], rows: Sequence[Mapping[str, Any]],
                       ref_rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    """Learning curves, bar chart and deployment maps of a one-setting sweep (skipped when nothing finished)."""
    if not rows:
        return []
    paths = [plots.plot_learning_curves(rows, ref_rows, out / "learning_curves.png"),
             plots.plot_bars(rows, ref_rows, out / "deployment_ee.png")]
    first: dict[str, dict[str, Any]] = {}
    for spec in sorted(sweep.train, key=lambda s: s.seed):
        if spec.key in results and spec.algo not in first:
            first[spec.algo] = results[spec.key]
    setting, ref_spec = next(iter(sweep.references.items()))
    refs = results.get(ref_spec.key)
    config = next(s.config for s in sweep.train if s.setting == setting)
    paths.append(plots.plot_deployment_maps(first, refs, config, out / "deployment_maps.png"))
    paths.append(plots.plot_rate_cdf(first, refs, config, out / "ue_rate_cdf.png"))
    return paths
