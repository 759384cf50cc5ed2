"""``sb3-hcmix reproduce fig3|fig4|fig5|fig6|fig7|all``: the paper's sweeps with its four algorithms.

Every point of a figure is one setting (the budget's config with the swept field changed) trained for every algorithm
and seed; settings shared by several figures (the default configuration appears in all five) are run once. Outputs
under ``out`` (default ``results/reproduce-<budget>``): the run directories and reference files (``runs/``,
``references/``), and per figure ``<fig>.png`` (the paper's layout; fig3/fig4: (a) EE (b) capacity (c) energy),
``<fig>_deployment.png`` (the same with the final deployment's EE / capacity / energy), ``<fig>.csv`` and
``<fig>.json``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from env import AeBSConfig
from env.config import OBS_MODES
from experiments import plots, tables
from experiments.algorithms import PAPER_ALGOS, display_name
from experiments.reference_jobs import optimizer_safety_net_note
from experiments.rundir import claim_output_dir, write_json_atomic
from experiments.specs import setting_slug
from experiments.sweeps import (
    FIGURES,
    ExperimentOptions,
    Sweep,
    default_out,
    execute_sweep,
    plan_sweep,
    report_outcome,
)


def parse_figures(names: Sequence[str]) -> list[str]:
    """``["all"]`` -> every figure; otherwise the names, validated and deduplicated in order."""
    out: list[str] = []
    for name in names:
        if name == "all":
            out.extend(FIGURES)
        elif name in FIGURES:
            out.append(name)
        else:
            raise ValueError(f"figure must be one of {[*FIGURES, 'all']}, got {name!r}")
    return list(dict.fromkeys(out))


#: Observation modes of ``reproduce`` by default: the paper's (its figures) and the local one side by side.
REPRODUCE_OBS_MODES: tuple[str, ...] = ("paper", "local")


def obs_modes_of(opts: ExperimentOptions) -> tuple[str, ...]:
    """The observation modes a reproduction runs: an ``obs_mode`` config override, else ``opts.obs_modes``."""
    if "obs_mode" in (opts.config or {}):
        return (str(opts.config["obs_mode"]),)
    modes = tuple(dict.fromkeys(opts.obs_modes)) if opts.obs_modes else REPRODUCE_OBS_MODES
    for mode in modes:
        if mode not in OBS_MODES:
            raise ValueError(f"obs_modes must be a subset of {list(OBS_MODES)}, got {mode!r}")
    return modes


def variant(algo: str, obs_mode: str) -> str:
    """The name of an algorithm's line in a figure: ``algo`` in the paper's observation mode, ``algo+<mode>`` else."""
    return algo if obs_mode == "paper" else f"{algo}+{obs_mode}"


def build_reproduce_sweep(figures: Sequence[str], opts: ExperimentOptions) -> tuple[Sweep, dict[str, Any]]:
    """One sweep over the settings of all requested figures (shared settings once), in every observation mode."""
    # 1 unless asked: the budgets' reproduce_timesteps (and the figures in docs/RESULTS.md) are for one copy
    n_envs = 1 if opts.n_envs is None else opts.n_envs
    plan = plan_sweep(opts, PAPER_ALGOS, "reproduce_seeds", "reproduce_timesteps", n_envs=n_envs)
    modes = obs_modes_of(opts)
    sweep = Sweep(name=f"reproduce-{'-'.join(figures)}-{plan.budget.name}")
    points: dict[str, list[tuple[dict[str, Any], Any, Any]]] = {}
    for name in figures:
        fig = FIGURES[name]
        pts = []
        for mode in modes:
            for cfg in fig.settings({**plan.config, "obs_mode": mode}):
                sweep.add_setting(cfg, plan.algos, range(plan.n_seeds), plan.timesteps, plan.hyperparams,
                                  plan.source, plan.eval, plan.references, n_envs=n_envs)
                full = AeBSConfig.from_dict(cfg).to_dict()
                pts.append((full, cfg[fig.x_field], cfg.get(fig.series_field) if fig.series_field else None))
        points[name] = pts
    info = {"budget": plan.budget.name, "figures": list(figures), "algos": list(plan.algos), "seeds": plan.n_seeds,
            "timesteps": plan.timesteps, "hyperparams": plan.source, "base_config": plan.config,
            "obs_modes": list(modes), "points": points, "n_envs": n_envs}
    return sweep, info


def run_reproduce(figures: Sequence[str], opts: ExperimentOptions, metric_kind: str = "episode",
                  log: Callable[[str], None] | None = None) -> int:
    """The ``reproduce`` command; returns the exit status (0: all runs finished, 1: some failed)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    t0 = time.perf_counter()
    figures = parse_figures(figures)
    sweep, info = build_reproduce_sweep(figures, opts)
    out = Path(opts.out) if opts.out else default_out("reproduce", info["budget"])
    claim_output_dir(out)  # refuses a folder that is not an output of ours, before any work
    n_settings = len(sweep.references)
    log(f"reproduce {' '.join(figures)}: {n_settings} settings x {len(info['algos'])} algorithms x {info['seeds']} "
        f"seed(s) x {info['timesteps']} env steps = {len(sweep.train)} runs; output in {out}")
    report, results = execute_sweep(sweep, opts, out, log)
    note = optimizer_safety_net_note(results[r.key] for r in sweep.references.values() if r.key in results)
    if note:
        log(note)
    rows, ref_rows = tables.aggregate(sweep.train, sweep.references, results)
    by_setting: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_setting.setdefault(r["setting"], []).append(r)
    paths: list[Path] = []
    for name in figures:
        fig = FIGURES[name]
        fig_rows: list[dict[str, Any]] = []
        fig_refs: list[dict[str, Any]] = []
        for cfg, x, series in info["points"][name]:
            slug = setting_slug(cfg)
            for r in by_setting.get(slug, []):
                fig_rows.append({**r, "algo": variant(r["algo"], cfg["obs_mode"]), "figure": name, "x": x,
                                 "series": series})
            for r in ref_rows:
                if r["setting"] == slug:
                    fig_refs.append({**r, "figure": name, "x": x, "series": series, "obs_mode": cfg["obs_mode"]})
        print_figure_table(fig, fig_rows, metric_kind)
        paths += tables.write_results(out, name, fig_rows, fig_refs, {"figure": name, "title": fig.title,
                                                                      "x_field": fig.x_field,
                                                                      "series_field": fig.series_field})
        if fig_rows:
            paths.append(plots.plot_figure(fig, fig_rows, out / f"{name}.png", metric_kind))
            other = "deployment" if metric_kind == "episode" else "episode"
            paths.append(plots.plot_figure(fig, fig_rows, out / f"{name}_{other}.png", other))
    wall = time.perf_counter() - t0
    write_json_atomic(out / "run_info.json", {"command": "reproduce", "settings": {k: v for k, v in info.items()
                                                                                  if k != "points"},
                                              "wall_s": wall, "optimizer_safety_net": note, "ran": report.ran, "skipped": report.skipped,
                                              "total": report.total,
                                              "failures": [{"key": k, "error": e} for k, e in report.failures]})
    return report_outcome(paths, wall, report)


def print_figure_table(fig: Any, rows: Sequence[dict[str, Any]], metric_kind: str) -> None:
    """One pivot table per panel: algorithms (x series) down, the swept values across."""
    metric_of = {"ee": ("episode_ee" if metric_kind == "episode" else "deployment_ee", "{:.3f}"),
                 "capacity": ("capacity" if metric_kind == "episode" else "final_capacity", "{:,.0f}"),
                 "energy": ("energy" if metric_kind == "episode" else "final_energy", "{:,.0f}")}
    panels = list(fig.panels)
    if "ee" in panels and metric_kind == "episode":
        metric_of["deployment"] = ("deployment_ee", "{:.3f}")
        panels.append("deployment")
    xs = list(fig.x_values)
    for panel in panels:
        metric, pattern = metric_of[panel]
        headers = [("series / " if fig.series_field else "") + "algorithm"] + [f"{fig.x_field}={x}" for x in xs]
        body = []
        series = fig.series_values if fig.series_field else (None,)
        for s in series:
            for algo in dict.fromkeys(r["algo"] for r in rows):
                cells = [(f"{s} / " if s is not None else "") + display_name(algo)]
                for x in xs:
                    match = [r for r in rows if r["algo"] == algo and r["x"] == x and r["series"] == s]
                    cells.append(tables.fmt(match[0][f"{metric}_mean"], match[0][f"{metric}_ci95"], pattern)
                                 if match else "-")
                body.append(cells)
        title = f"{fig.name} {panel} ({metric}): {fig.title}"
        print(tables.plain_table(headers, body, title, "mean ± 95% CI"))
        print()
