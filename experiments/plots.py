"""Plots of ``compare`` and ``reproduce`` (matplotlib, Agg backend, PNG files).

- :func:`plot_learning_curves`: deployment EE vs environment steps, mean over seeds with a 95 % CI band, the
  random / k-means references as horizontal lines;
- :func:`plot_bars`: final deployment EE per algorithm (95 % CI error bars) with the three references as lines;
- :func:`plot_deployment_maps`: each algorithm's final layout on evaluation episode 0 (the same start for every
  algorithm), UEs coloured by their serving AeBS (a red x on those below the minimum rate), next to the k-means,
  k-means snapped and optimized layouts;
- :func:`plot_rate_cdf`: the CDF of the UE rates of the same layouts, with the minimum rate;
- :func:`plot_figure`: the paper's Figs. 3–7 (fig3/fig4: (a) EE (b) capacity (c) energy; fig5: EE per channel
  scenario; fig6/fig7: EE).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display needed (headless machines, worker processes)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments.algorithms import ALGOS, display_name  # noqa: E402
from sb3_hcmix.serialization import atomic_path  # noqa: E402

#: One colour and marker per algorithm, stable across plots.
STYLE: dict[str, tuple[str, str]] = {
    "hcmix": ("tab:red", "o"),
    "qmix": ("tab:blue", "s"),
    "vdn": ("tab:green", "^"),
    "iddpg": ("tab:purple", "v"),
    "ddpg": ("tab:orange", "D"),
    "ippo": ("tab:pink", "*"),
    "td3": ("tab:brown", "P"),
    "sac": ("tab:gray", "X"),
    "isac": ("tab:olive", "h"),
}
REF_STYLE = {"random": ("black", ":"), "kmeans": ("black", "--"), "optimized": ("black", "-.")}
REF_LABEL = {"random": "random layout", "kmeans": "k-means layout", "optimized": "optimized layout"}


def _order(algos: Sequence[str]) -> list[str]:
    def rank(name: str) -> tuple[int, str]:
        algo, _, mode = name.partition("+")
        return (ALGOS.index(algo) if algo in ALGOS else len(ALGOS), mode)

    return sorted(set(algos), key=rank)


def _style(name: str) -> tuple[str, str]:
    """Colour and marker of an algorithm; a variant ``algo+<obs_mode>`` keeps the colour with a hollow-looking x."""
    algo, _, mode = name.partition("+")
    color, marker = STYLE.get(algo, ("k", "o"))
    return (color, "x") if mode else (color, marker)


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Save atomically (temp file + rename): an interrupted save never leaves a truncated PNG."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=130, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _ref_values(ref_rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    # The three layouts only: the heuristic flights are reported in the tables, and two more lines would crowd
    # the curves.
    return {r["reference"]: r["deployment_ee_mean"] for r in ref_rows
            if r["reference"] in REF_STYLE and _finite(r["deployment_ee_mean"])}


def plot_learning_curves(rows: Sequence[Mapping[str, Any]], ref_rows: Sequence[Mapping[str, Any]],
                         path: str | os.PathLike[str], title: str = "") -> Path:
    """Deployment EE during training (mean over seeds, 95 % CI band) per algorithm."""
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    by_algo = {r["algo"]: r for r in rows}
    for algo in _order(by_algo):
        curve = by_algo[algo]["learning_curve"]
        x = np.asarray(curve["env_steps"], dtype=float)
        if x.size == 0:
            continue
        m = np.asarray(curve["deployment_ee_mean"], dtype=float)
        h = np.asarray([v if _finite(v) else np.nan for v in curve["deployment_ee_ci95"]], dtype=float)
        color, marker = _style(algo)
        ax.plot(x, m, color=color, marker=marker, markersize=3,
                label=f"{display_name(algo)} (n={by_algo[algo]['n_seeds']})")
        if np.any(np.isfinite(h)):
            ax.fill_between(x, m - h, m + h, color=color, alpha=0.15, linewidth=0)
    for name, value in _ref_values(ref_rows).items():
        if name == "optimized":
            continue  # far above the learners; on the bar chart instead, so the curves keep their resolution
        color, ls = REF_STYLE[name]
        ax.axhline(value, color=color, linestyle=ls, linewidth=1, label=REF_LABEL[name])
    ax.set_xlabel("Environment steps")
    ax.set_ylabel("Deployment EE (Mbit/J)")
    ax.set_title(title or "Learning curves (deterministic evaluation, 95% CI over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def plot_bars(rows: Sequence[Mapping[str, Any]], ref_rows: Sequence[Mapping[str, Any]],
              path: str | os.PathLike[str], title: str = "") -> Path:
    """Final deployment EE (and episode EE) per algorithm with 95 % CI, references as horizontal lines."""
    by_algo = {r["algo"]: r for r in rows}
    algos = _order(by_algo)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(algos) + 2.5), 4.5))
    x = np.arange(len(algos))
    width = 0.38
    for offset, metric, label, alpha in ((-width / 2, "deployment_ee", "deployment EE (hover, final layout)", 0.9),
                                         (width / 2, "episode_ee", "episode EE (with flight)", 0.45)):
        means = [by_algo[a][f"{metric}_mean"] for a in algos]
        errs = [by_algo[a][f"{metric}_ci95"] if _finite(by_algo[a][f"{metric}_ci95"]) else 0.0 for a in algos]
        colors = [_style(a)[0] for a in algos]
        ax.bar(x + offset, means, width, yerr=errs, color=colors, alpha=alpha, capsize=4, label=label,
               edgecolor="black", linewidth=0.5)
    for name, value in _ref_values(ref_rows).items():
        color, ls = REF_STYLE[name]
        ax.axhline(value, color=color, linestyle=ls, linewidth=1.2, label=f"{REF_LABEL[name]} ({value:.2f})")
    ax.set_xticks(x, [display_name(a) for a in algos], rotation=15)
    ax.set_ylabel("Energy efficiency (Mbit/J)")
    ax.set_title(title or "Deployment energy efficiency (mean ± 95% CI)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, path)


def _ue_xy(config: Mapping[str, Any], seed: int | None = None) -> np.ndarray:
    """The UEs of the evaluation episode reset with ``seed`` (a resampled layout is the episode's own), or the
    config's fixed layout (``seed=None``)."""
    from env import AeBSConfig, MultiAeBSJointEnv

    env = MultiAeBSJointEnv(AeBSConfig.from_dict(dict(config)))
    if seed is not None:
        env.reset(seed=int(seed))
    return env.ue_xy.copy()


def _draw_layout(ax: Any, config: Mapping[str, Any], ue_xy: np.ndarray, final_xy: np.ndarray, tx_power_w: np.ndarray,
                 initial_xy: np.ndarray | None, title: str, color: str) -> None:
    from env import AeBSConfig
    from env.physics import evaluate_deployment

    cfg = AeBSConfig.from_dict(dict(config))
    metrics = evaluate_deployment(final_xy, ue_xy, tx_power_w, cfg)
    assoc = np.asarray(metrics.association)
    cmap = plt.get_cmap("tab20")
    ax.scatter(ue_xy[:, 0], ue_xy[:, 1], s=6, c=[cmap(int(a) % 20) for a in assoc], alpha=0.8, linewidths=0)
    below = np.asarray(metrics.ue_rate_bps) < cfg.min_rate_bps
    if below.any():  # the users the layout leaves below the minimum rate
        ax.scatter(ue_xy[below, 0], ue_xy[below, 1], s=22, c="red", marker="x", linewidths=0.9, zorder=2)
    if initial_xy is not None:
        for (x0, y0), (x1, y1) in zip(initial_xy, final_xy):
            ax.plot([x0, x1], [y0, y1], color="gray", linewidth=0.6, alpha=0.6)
        ax.scatter(initial_xy[:, 0], initial_xy[:, 1], s=18, facecolors="none", edgecolors="gray", linewidths=0.8)
    ax.scatter(final_xy[:, 0], final_xy[:, 1], s=46, c=color, marker="^", edgecolors="black", linewidths=0.6,
               zorder=3)
    ee = float(metrics.energy_efficiency) * 1e-6
    ax.set_title(f"{title}\nEE {ee:.2f} Mbit/J, coverage {float(metrics.coverage):.0%}", fontsize=9)
    ax.set_xlim(0, cfg.area_m)
    ax.set_ylim(0, cfg.area_m)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def plot_deployment_maps(results_by_algo: Mapping[str, Mapping[str, Any]], references: Mapping[str, Any] | None,
                         config: Mapping[str, Any], path: str | os.PathLike[str], episode: int = 0) -> Path:
    """Final layouts of every algorithm on evaluation episode ``episode``, plus the k-means / optimized layouts.

    Args:
        results_by_algo: algo -> metrics.json of one run (the table's first seed).
        references: the reference file of the setting (or None).
        config: the setting's config dict.
        path: output PNG.
        episode: which evaluation episode to draw (all algorithms start from the same layout in it).
    """
    panels, ue_xy = _episode_panels(results_by_algo, references, config, episode)
    n = max(1, len(panels))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.6 * rows), squeeze=False)
    for ax, (title, final, tx, initial, color) in zip(axes.flat, panels):
        _draw_layout(ax, config, ue_xy, final, tx, initial, title, color)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"Final deployments (evaluation episode {episode}; grey: start -> end; UEs coloured by serving AeBS; "
                 "red x: below the minimum rate)", fontsize=10)
    return _save(fig, path)


#: The reference layouts drawn beside the learners: label, key of the layouts in a reference file.
_REFERENCE_LAYOUTS = (("k-means", "kmeans_layouts"), ("k-means snapped", "kmeans_snapped_layouts"),
                      ("k-means snapped, best restart", "kmeans_snapped_best_layouts"),
                      ("optimized", "optimized_layouts"))


def _episode_panels(results_by_algo: Mapping[str, Mapping[str, Any]], references: Mapping[str, Any] | None,
                    config: Mapping[str, Any], episode: int
                    ) -> tuple[list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None, str]], np.ndarray]:
    """(title, final layout, transmit powers, initial layout, colour) of every algorithm's first seed and of the
    reference layouts on one evaluation episode, and that episode's UE positions."""
    panels: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None, str]] = []
    seed = None
    for algo in _order(results_by_algo):
        ev = results_by_algo[algo]["evaluation"]
        seed = ev["seeds"][episode] if "seeds" in ev else None
        panels.append((f"{display_name(algo)} (seed {results_by_algo[algo]['seed']})",
                       np.asarray(ev["final_layouts"][episode], float), np.asarray(ev["tx_power_w"][episode], float),
                       np.asarray(ev["initial_layouts"][episode], float), _style(algo)[0]))
    if references is not None and results_by_algo:
        tx = panels[0][2]
        for name, key in _REFERENCE_LAYOUTS:
            layout = references.get(key)
            if not layout:
                continue
            arr = np.array([[np.nan if v is None else v for v in p] for p in layout[episode]], dtype=float)
            if np.all(np.isfinite(arr)):
                panels.append((f"{name} reference", arr, tx, None, "white"))
    return panels, _ue_xy(config, seed)


def plot_rate_cdf(results_by_algo: Mapping[str, Mapping[str, Any]], references: Mapping[str, Any] | None,
                  config: Mapping[str, Any], path: str | os.PathLike[str], episode: int = 0) -> Path:
    """The CDF of the UE rates of every algorithm's final layout (first seed) and of the reference layouts on
    evaluation episode ``episode``, with the minimum rate as a vertical line: who gets how much."""
    from env import AeBSConfig
    from env.physics import evaluate_deployment

    cfg = AeBSConfig.from_dict(dict(config))
    panels, ue_xy = _episode_panels(results_by_algo, references, config, episode)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ref_styles = {"k-means reference": ("black", "--"), "k-means snapped reference": ("dimgray", "-"),
                  "optimized reference": ("black", "-.")}
    n_algos = len(results_by_algo)  # the panels list the algorithms first, then the references
    for i, (title, final, tx, _initial, color) in enumerate(panels):
        rates = np.sort(np.asarray(evaluate_deployment(final, ue_xy, tx, cfg).ue_rate_bps)) * 1e-6
        share = np.arange(1, rates.size + 1) / rates.size
        if i < n_algos:
            ax.step(rates, share, where="post", color=color, label=title, linewidth=1.4)
        else:
            ref_color, ref_line = ref_styles.get(title, ("black", ":"))
            ax.step(rates, share, where="post", color=ref_color, linestyle=ref_line, label=title, linewidth=1.1)
    ax.axvline(cfg.min_rate_bps * 1e-6, color="red", linewidth=0.8, label=f"minimum {cfg.min_rate_bps * 1e-6:g} Mbit/s")
    ax.set_xscale("log")
    ax.set_xlabel("UE rate (Mbit/s)")
    ax.set_ylabel("share of UEs at or below")
    ax.set_title(f"UE rates on evaluation episode {episode}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


# ============================================================================================== paper figures
PANEL_INFO = {
    "ee": ("Energy efficiency (Mbit/Joule)", "ee"),
    "capacity": ("Capacity (Mbit/s)", "capacity"),
    "energy": ("Energy consumption (Joule)", "energy"),
}


def plot_figure(figure: Any, points: Sequence[Mapping[str, Any]], path: str | os.PathLike[str],
                metric_kind: str = "episode") -> Path:
    """One of the paper's Figs. 3–7 from aggregated rows.

    Args:
        figure: a :class:`experiments.sweeps.Figure`.
        points: rows of :func:`experiments.tables.aggregate` with ``x`` and ``series`` added.
        path: output PNG.
        metric_kind: ``"episode"`` (the paper's quantities: means over the episode, flight included) or
            ``"deployment"`` (EE of the final layout; capacity / energy of the final step).
    """
    metric_of = {"ee": "episode_ee" if metric_kind == "episode" else "deployment_ee",
                 "capacity": "capacity" if metric_kind == "episode" else "final_capacity",
                 "energy": "energy" if metric_kind == "episode" else "final_energy"}
    if figure.series_field is None:
        n = len(figure.panels)
        fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 3.9), squeeze=False)
        for i, (ax, panel) in enumerate(zip(axes.flat, figure.panels)):
            metric = metric_of[panel]
            for algo in _order([p["algo"] for p in points]):
                pts = sorted((p for p in points if p["algo"] == algo), key=lambda p: p["x"])
                _line(ax, pts, metric, display_name(algo), *_style(algo))
            ax.set_xlabel(figure.x_label)
            ax.set_ylabel(PANEL_INFO[panel][0])
            if n > 1:
                ax.set_title(f"({chr(ord('a') + i)}) {PANEL_INFO[panel][0].split(' (')[0]}", fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    else:
        # fig5: the paper's panel (HCMIX-DDPG, one line per channel scenario), then one panel per scenario
        series = list(figure.series_values)
        fig, axes = plt.subplots(1, 1 + len(series), figsize=(4.4 * (1 + len(series)), 3.9), squeeze=False)
        metric = metric_of["ee"]
        main_algo = "hcmix" if any(p["algo"] == "hcmix" for p in points) else _order([p["algo"] for p in points])[0]
        ax = axes.flat[0]
        markers = "os^vD"
        for j, s in enumerate(series):
            pts = sorted((p for p in points if p["algo"] == main_algo and p["series"] == s), key=lambda p: p["x"])
            _line(ax, pts, metric, str(s).replace("_", " "), f"C{j}", markers[j % len(markers)])
        ax.set_title(f"{display_name(main_algo)}: channel conditions", fontsize=10)
        ax.set_xlabel(figure.x_label)
        ax.set_ylabel(PANEL_INFO["ee"][0])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        for ax, s in zip(axes.flat[1:], series):
            for algo in _order([p["algo"] for p in points]):
                pts = sorted((p for p in points if p["algo"] == algo and p["series"] == s), key=lambda p: p["x"])
                _line(ax, pts, metric, display_name(algo), *_style(algo))
            ax.set_title(str(s).replace("_", " "), fontsize=10)
            ax.set_xlabel(figure.x_label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    kind = "episode means (flight included)" if metric_kind == "episode" else "final deployment"
    fig.suptitle(f"{figure.name}: {figure.title} -- {kind}, mean ± 95% CI", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _line(ax: Any, pts: Sequence[Mapping[str, Any]], metric: str, label: str, color: str, marker: str) -> None:
    if not pts:
        return
    x = np.array([p["x"] for p in pts], dtype=float)
    m = np.array([p[f"{metric}_mean"] for p in pts], dtype=float)
    h = np.array([p[f"{metric}_ci95"] if _finite(p[f"{metric}_ci95"]) else 0.0 for p in pts], dtype=float)
    ax.errorbar(x, m, yerr=h, color=color, marker=marker, markersize=4, capsize=3, linewidth=1.2, label=label)
