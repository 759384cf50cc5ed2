"""Where the optimized layout's EE comes from: how its AeBSs sit relative to the UEs, against k-means.

For each evaluation episode (the UE layout and transmit powers a learner is scored on) it takes the k-means and
optimized layouts the learners are scored against (``env.evaluation.reference_scores``, optimizer budget 8),
50 random layouts, and two snapped layouts: every k-means (or random) site moved onto its nearest UE. It prints their
hover EE, how close each AeBS is to a UE, how many UEs it serves, which share of the UEs the 3 busiest AeBSs serve
and which share of the capacity the 10 best-served UEs carry. ``--run-dirs`` adds the final layouts of trained runs
(``sb3-hcmix train`` / ``compare`` run directories; deterministic episodes on the same episode seeds), one row per
algorithm over its runs.

``--refine R ...`` asks how far the k-means-snapped layout (the site hint's teacher, docs/MODEL.md §6) is from the
optimum by small moves and by relocations (issue 21): rows for the k-means-snapped layout, and for the sites of
``site_hint="kmeans_snapped_best"``, improved by compass moves that keep every AeBS within R m of its start site
(what a policy that stays near its teacher can find), and the k-means-snapped layout improved by relocations of one
AeBS onto any UE alternated with compass moves, without a radius (a local search like the optimizer's, from that
one start). Every move is the best improving one of its kind, scored in one batched
physics call; compass steps halve from 50 m down to 3 m.

``--relocations K ...`` asks how many role changes the gap needs: rows for the k-means-snapped layout after K greedy
relocations (each the best move of one AeBS onto any UE, M x N layouts in one batched call; no compass moves), and
the CPU time the relocations took per layout: a heuristic a user could run instead of a learner. For the first
relocation it also prints what a policy would fly through: the EE with the moved AeBS at 0%, 5%, ..., 100% of the
straight path from its site to its new one (the others hovering), the flight's length and how many UEs the AeBS
serves at the end. And it asks how often exploration would find such a move: of all single relocations of one
AeBS from the hinted sites onto a UE, the share that raises the EE (by > 0, 0.2, 0.4 Mbit/J), and the chance that
a uniform random target within 1,000 m per axis of an AeBS's site, moved onto its nearest UE (``hint_snap_to_ue``),
is one of them.

    python benchmarks/optimized_structure.py                      # the 5 episodes of learning_diagnostics.py
    python benchmarks/optimized_structure.py --seed 100000 --episodes 10
    python benchmarks/optimized_structure.py --run-dirs results/compare-paper/runs/*/hcmix-*/seed*
    python benchmarks/optimized_structure.py --seed 100000 --episodes 10 --refine 10 25 50 100
``--restarts N ...`` asks what choosing among k-means's restarts buys: rows for k-means snapped with ``N``
restarts, the one whose snapped layout has the highest objective kept (``kmeans_snapped_layout(select=
"objective")`` at the episode's transmit powers, the reference keeps the best inertia), and the CPU time per layout.

    python benchmarks/optimized_structure.py --seed 100000 --episodes 10 --relocations 1 2 3 5 10
    python benchmarks/optimized_structure.py --seed 100000 --episodes 10 --restarts 1 10 20 50
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from env import AeBSConfig, MultiAeBSJointEnv
from env import references as refs
from env.evaluation import evaluate_deployment_policy, reference_scores
from env.evaluation.statistics import mean_confidence_interval
from env.physics import evaluate_deployment
from env.references.optimizer import _DIRECTIONS, _PATTERN_STEP_MIN_M, _PATTERN_STEP_START_M
from experiments.algorithms import display_name, load_model


def snap_to_nearest_ue(aebs_xy: np.ndarray, ue_xy: np.ndarray) -> np.ndarray:
    """Each AeBS moved onto its nearest UE (two AeBSs may share one: the layout is a probe, not a deployment)."""
    d = np.linalg.norm(aebs_xy[:, None] - ue_xy[None], axis=-1)
    return ue_xy[d.argmin(axis=1)].copy()


def _best_move(xy: np.ndarray, ks: np.ndarray, new_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray,
               config: AeBSConfig, ee_now: float) -> tuple[np.ndarray, float] | None:
    """The best of the layouts that move AeBS ``ks[c]`` to ``new_xy[c]``, if it beats ``ee_now`` and keeps every
    AeBS ``min_separation_m`` from the others; None otherwise."""
    others = np.linalg.norm(new_xy[:, None] - xy[None], axis=-1)  # (C, M)
    others[np.arange(ks.size), ks] = np.inf
    ok = np.flatnonzero(others.min(axis=1) >= config.min_separation_m)
    if ok.size == 0:
        return None
    cands = np.repeat(xy[None], ok.size, axis=0)
    cands[np.arange(ok.size), ks[ok]] = new_xy[ok]
    ee = evaluate_deployment(cands, ue, tx, config).energy_efficiency
    best = int(np.argmax(ee))
    return (cands[best], float(ee[best])) if ee[best] > ee_now * (1 + 1e-12) else None


def refine(start_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray, config: AeBSConfig, radius_m: float = np.inf,
           relocate: bool = False, max_moves: int = 1000) -> np.ndarray:
    """``start_xy`` improved by best-improvement moves (module docstring): compass moves that keep every AeBS
    within ``radius_m`` of its start; with ``relocate``, also moves of one AeBS onto any UE, alternated with them.
    The compass moves are the optimizer's (its directions and step schedule), restricted to the radius."""
    xy = np.array(start_xy, dtype=np.float64)
    m = xy.shape[0]
    ee_now = float(evaluate_deployment(xy, ue, tx, config).energy_efficiency)
    ks_compass = np.repeat(np.arange(m), len(_DIRECTIONS))
    ks_hop, hop_xy = np.repeat(np.arange(m), ue.shape[0]), np.tile(ue, (m, 1))
    for _ in range(max_moves):
        moved = False
        if relocate:
            found = _best_move(xy, ks_hop, hop_xy, ue, tx, config, ee_now)
            if found is not None:
                (xy, ee_now), moved = found, True
        step_m = _PATTERN_STEP_START_M
        while step_m >= _PATTERN_STEP_MIN_M:
            new_xy = np.clip(xy[ks_compass] + step_m * np.tile(_DIRECTIONS, (m, 1)), 0.0, config.area_m)
            inside = np.linalg.norm(new_xy - start_xy[ks_compass], axis=1) <= radius_m
            found = (_best_move(xy, ks_compass[inside], new_xy[inside], ue, tx, config, ee_now)
                     if inside.any() else None)
            if found is None:
                step_m *= 0.5
            else:
                (xy, ee_now), moved = found, True
        if not moved:
            break
    return xy


def relocations(start_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray, config: AeBSConfig,
                counts: list[int]) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """``start_xy`` after each of ``counts`` greedy relocations (the best improving move of one AeBS onto any UE),
    and the CPU seconds the first K of them took; a layout no relocation improves any more stays as it is."""
    xy = np.array(start_xy, dtype=np.float64)
    m = xy.shape[0]
    ee_now = float(evaluate_deployment(xy, ue, tx, config).energy_efficiency)
    ks_hop, hop_xy = np.repeat(np.arange(m), ue.shape[0]), np.tile(ue, (m, 1))
    layouts, cpu_s = {}, {}
    t0 = time.process_time()
    for k in range(max(counts) + 1):
        if k in counts:
            layouts[k], cpu_s[k] = xy.copy(), time.process_time() - t0
        if k < max(counts):
            found = _best_move(xy, ks_hop, hop_xy, ue, tx, config, ee_now)
            if found is not None:
                xy, ee_now = found
    return layouts, cpu_s


def relocation_path(start_xy: np.ndarray, moved_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray,
                    config: AeBSConfig) -> dict[str, object]:
    """The one AeBS ``moved_xy`` moved from ``start_xy``, flown in 21 points along the straight line between its two
    sites while the others hover: the EE (Mbit/J) at each point, the length (m), the UEs it serves at the end."""
    (k,) = np.flatnonzero(np.any(moved_xy != start_xy, axis=1))
    fractions = np.linspace(0.0, 1.0, 21)
    path = np.repeat(start_xy[None], fractions.size, axis=0)
    path[:, k] = (1 - fractions[:, None]) * start_xy[k] + fractions[:, None] * moved_xy[k]
    return {"ee": evaluate_deployment(path, ue, tx, config).energy_efficiency / 1e6,
            "length_m": float(np.linalg.norm(moved_xy[k] - start_xy[k])),
            "served": float(evaluate_deployment(moved_xy, ue, tx, config).ues_per_aebs[k])}


#: Radius (m per axis) of the random held targets whose odds ``--relocations`` prints (the snapped runs' R).
_ODDS_RADIUS_M = 1000.0
#: EE gains (Mbit/J) of a single relocation the odds are counted for.
_ODDS_GAINS = (0.0, 0.2, 0.4)


def relocation_odds(sites_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray, config: AeBSConfig,
                    rng: np.random.Generator, n_targets: int = 4000) -> dict[float, tuple[float, float]]:
    """For each gain g of :data:`_ODDS_GAINS`: (the share of the single relocations of one AeBS from ``sites_xy``
    onto a UE that raise the EE by more than g Mbit/J, the chance that a uniform target within
    :data:`_ODDS_RADIUS_M` per axis of an AeBS's site, moved onto its nearest UE, is one of them; mean over AeBSs).
    Relocations that come within ``min_separation_m`` of another AeBS count as not raising it."""
    m, n_ue = sites_xy.shape[0], ue.shape[0]
    ks, hop_xy = np.repeat(np.arange(m), n_ue), np.tile(ue, (m, 1))
    layouts = np.repeat(sites_xy[None], ks.size, axis=0)
    layouts[np.arange(ks.size), ks] = hop_xy
    others = np.linalg.norm(hop_xy[:, None] - sites_xy[None], axis=-1)
    others[np.arange(ks.size), ks] = np.inf
    base = float(evaluate_deployment(sites_xy, ue, tx, config).energy_efficiency)
    gain = (evaluate_deployment(layouts, ue, tx, config).energy_efficiency - base) / 1e6
    gain = np.where(others.min(axis=1) >= config.min_separation_m, gain, -np.inf).reshape(m, n_ue)
    targets = sites_xy[:, None] + _ODDS_RADIUS_M * rng.uniform(-1.0, 1.0, (m, n_targets, 2))
    nearest = np.argmin(np.sum((targets[:, :, None] - ue[None, None]) ** 2, axis=-1), axis=-1)  # (M, targets)
    return {g: (float(np.mean(gain > g)), float(np.mean(np.take_along_axis(gain, nearest, axis=1) > g)))
            for g in _ODDS_GAINS}


def structure(aebs_xy: np.ndarray, ue_xy: np.ndarray, tx_w: np.ndarray, config: AeBSConfig,
              start_xy: np.ndarray | None = None) -> dict[str, float]:
    m = evaluate_deployment(aebs_xy, ue_xy, tx_w, config)
    d = np.linalg.norm(aebs_xy[:, None] - ue_xy[None], axis=-1)
    rates = np.sort(m.ue_rate_bps)[::-1]
    moved = np.linalg.norm(aebs_xy - start_xy, axis=1) if start_xy is not None else np.full(1, np.nan)
    return {
        "ee": float(m.energy_efficiency) / 1e6,
        "coverage": float(m.coverage),
        "jain": float(m.jain_index),
        "p5_mbps": float(m.p5_rate_bps) / 1e6,
        "moved_m": float(moved.mean()),
        "nearest_ue_m": float(np.median(d.min(axis=1))),
        "within_30m": float((d.min(axis=1) <= 30.0).mean()),
        "median_n_m": float(np.median(m.ues_per_aebs)),
        "busiest3_share": float(np.sort(m.ues_per_aebs)[-3:].sum() / config.n_ues),
        "top10_share": float(rates[:10].sum() / rates.sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=10_000, help="reset seed of the first episode (default 10000)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--optimizer-starts", type=int, default=8)
    parser.add_argument("--refine", type=float, nargs="*", default=[], metavar="R",
                        help="rows for k-means snapped refined within R m of its sites, and by relocations")
    parser.add_argument("--relocations", type=int, nargs="*", default=[], metavar="K",
                        help="rows for k-means snapped after K greedy relocations of one AeBS onto a UE")
    parser.add_argument("--restarts", type=int, nargs="*", default=[], metavar="N",
                        help="rows for k-means snapped keeping the best objective of N k-means restarts")
    parser.add_argument("--run-dirs", type=Path, nargs="*", default=[], metavar="DIR",
                        help="run directories (model.zip, spec.json) of any learner on the default configuration")
    args = parser.parse_args()
    if any(not np.isfinite(r) or r <= 0 for r in args.refine):
        parser.error(f"--refine: every radius must be a finite number of metres > 0, got {args.refine}")
    if any(k < 1 for k in args.relocations):
        parser.error(f"--relocations: every count must be an integer >= 1, got {args.relocations}")
    if any(n < 1 for n in args.restarts):
        parser.error(f"--restarts: every count must be an integer >= 1, got {args.restarts}")
    config = AeBSConfig()
    hinted = config.replace(site_hint="kmeans_snapped")  # the sites a zero residual lands on
    models = []
    for run in args.run_dirs:
        spec_path = run / "spec.json"
        if not spec_path.is_file() or not (run / "model.zip").is_file():
            parser.error(f"--run-dirs: {run} is not a finished run directory (no spec.json / model.zip)")
        spec = json.loads(spec_path.read_text())
        if AeBSConfig.from_dict(spec["config"]) != config:
            parser.error(f"--run-dirs: {run} was trained on another configuration than the default one")
        model = load_model(spec["algo"], str(run / "model.zip"), "cpu")
        # the final layouts of deterministic episodes on the reference episodes' seeds
        final = evaluate_deployment_policy(model, config, n_episodes=args.episodes, seed=args.seed).final_layouts
        models.append((f"learned: {display_name(spec['algo'])}", final))
    env = MultiAeBSJointEnv(config)
    scores = reference_scores(config, seed=args.seed, n_episodes=args.episodes, optimizer_starts=args.optimizer_starts)
    # name -> per episode -> per layout (random layouts, or one per run for the learners) -> the structure's numbers
    stats: dict[str, list[list[dict[str, float]]]] = {}
    relocation_cpu_s: dict[str, list[float]] = {}  # name -> per episode, the CPU time of its search
    first_paths: list[dict[str, object]] = []  # per episode, the flight of the first relocation
    odds: list[dict[float, tuple[float, float]]] = []  # per episode, relocation_odds from the hinted sites
    for i in range(args.episodes):
        seed = args.seed + i
        env.reset(seed=seed)
        ue, tx = env.sim.ue_xy, env.sim.tx_power_w
        km, opt = scores.kmeans_layouts[i], scores.optimized_layouts[i]
        rand = refs.random_layouts(config, np.random.default_rng(seed), 50)
        layouts: dict[str, list[np.ndarray]] = {
            "random (50 layouts)": list(rand),
            "random, snapped to the nearest UE": [snap_to_nearest_ue(r, ue) for r in rand],
            "k-means": [km],
            "k-means, snapped to the nearest UE": [snap_to_nearest_ue(km, ue)],
            "optimized": [opt],
        }
        for name, final in models:
            learned = final[i]
            layouts.setdefault(name, []).append(learned)
            layouts.setdefault(f"{name}, snapped to the nearest UE", []).append(snap_to_nearest_ue(learned, ue))
        starts: dict[str, np.ndarray] = {}
        if args.relocations:
            snapped = scores.kmeans_snapped_layouts[i]
            layouts["k-means snapped (the reference)"] = [snapped]
            moved, cpu_s = relocations(snapped, ue, tx, config, sorted(args.relocations))
            for k, lay in moved.items():
                name = f"k-means snapped, {k} greedy relocation(s) onto UEs"
                layouts[name], starts[name] = [lay], snapped
                relocation_cpu_s.setdefault(name, []).append(cpu_s[k])
            if 1 in moved and np.any(moved[1] != snapped):
                first_paths.append(relocation_path(snapped, moved[1], ue, tx, config))
            odds.append(relocation_odds(refs.hint_sites(ue, hinted), ue, tx, config, np.random.default_rng(seed)))
        for n in args.restarts:
            name = f"k-means snapped, the best objective of {n} restart(s)"
            start_s = time.process_time()
            layouts[name] = [refs.kmeans_snapped_layout(ue, config, np.random.default_rng(seed), n_init=n,
                                                        select="objective", tx_power_w=tx)]
            relocation_cpu_s.setdefault(name, []).append(time.process_time() - start_s)
        if args.refine:
            snapped = scores.kmeans_snapped_layouts[i]
            layouts["k-means snapped (the reference)"] = [snapped]
            for r in args.refine:
                name = f"k-means snapped, compass moves within {r:g} m of its sites"
                layouts[name], starts[name] = [refine(snapped, ue, tx, config, radius_m=r)], snapped
            name = "k-means snapped, relocations onto UEs and compass moves"
            layouts[name], starts[name] = [refine(snapped, ue, tx, config, relocate=True)], snapped
            layouts["the hinted sites (site_hint's k-means snapped: where a zero residual lands)"] = [
                refs.hint_sites(ue, hinted)]
            best = refs.hint_sites(ue, config.replace(site_hint="kmeans_snapped_best"))
            layouts["the best hinted sites (site_hint='kmeans_snapped_best')"] = [best]
            for r in args.refine:
                name = f"the best hinted sites, compass moves within {r:g} m of them"
                layouts[name], starts[name] = [refine(best, ue, tx, config, radius_m=r)], best
        for name, batch in layouts.items():
            stats.setdefault(name, []).append([structure(lay, ue, tx, config, starts.get(name)) for lay in batch])
    opt_ee = np.mean([episode[0]["ee"] for episode in stats["optimized"]])
    print(f"{args.episodes} episodes from reset seed {args.seed}, M = {config.n_aebs}, {config.n_ues} UEs, "
          f"optimizer budget {args.optimizer_starts}; means over episodes, for the learners mean ± 95% t-interval "
          "over runs (each run averaged over the episodes)")
    print("| layout | runs | EE (Mbit/J) | fraction of optimized | median distance AeBS to nearest UE (m) "
          "| AeBSs within 30 m of a UE | median UEs per AeBS | UEs on the 3 busiest AeBSs "
          "| capacity share of the 10 best-served UEs | coverage | Jain's index | 5th pct rate (Mbit/s) "
          "| mean move from the start (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    formats = {"ee": ".2f", "fraction": ".2f", "nearest_ue_m": ".0f", "within_30m": ".0%", "median_n_m": ".1f",
               "busiest3_share": ".0%", "top10_share": ".0%", "coverage": ".1%", "jain": ".2f", "p5_mbps": ".1f",
               "moved_m": ".0f"}
    for name, per_episode in stats.items():
        learned = name.startswith("learned")
        cells = []
        for key, fmt in formats.items():
            field = "ee" if key == "fraction" else key
            # (episodes, layouts) -> one value per layout, averaged over the episodes
            values = np.array([[item[field] for item in episode] for episode in per_episode]).mean(axis=0)
            if key == "fraction":
                values = values / opt_ee
            if not np.isfinite(values).all():
                cells.append("-")
            elif learned and len(values) > 1:
                summary = mean_confidence_interval(values)
                cells.append(f"{summary.mean:{fmt}} ± {summary.half_width:{fmt}}")
            else:
                cells.append(f"{values.mean():{fmt}}")
        runs = len(per_episode[0]) if learned else "-"
        print(f"| {name} | {runs} | " + " | ".join(cells) + " |")
    for name, per_episode_s in relocation_cpu_s.items():
        print(f"{name}: {1e3 * np.mean(per_episode_s):.1f} CPU ms per layout for the search (mean over episodes)")
    if first_paths:
        ee = np.array([p["ee"] for p in first_paths])  # (episodes, 21)
        lengths = [p["length_m"] for p in first_paths]
        print(f"the first relocation, over {len(first_paths)} episodes: flight {np.min(lengths):.0f}-{np.max(lengths):.0f} m "
              f"(mean {np.mean(lengths):.0f}), the moved AeBS serves {sorted({int(p['served']) for p in first_paths})} "
              f"UEs at the end; EE along the path (mean over episodes, 0% to 100% in 5% steps): "
              + " ".join(f"{v:.2f}" for v in ee.mean(axis=0))
              + f"; the lowest point per episode {ee.min(axis=1).min():.2f}-{ee.min(axis=1).max():.2f} Mbit/J; "
              f"points before the end below the start: {np.mean(ee[:, 1:-1] < ee[:, :1]):.0%}")
    for g in _ODDS_GAINS if odds else ():
        share, chance = (np.mean([episode[g][i] for episode in odds]) for i in (0, 1))
        print(f"single relocations from the hinted sites raising the EE by > {g:g} Mbit/J: {share:.1%} of them; "
              f"a random target within {_ODDS_RADIUS_M:g} m per axis, snapped, is one with chance {chance:.1%} "
              f"(means over the episodes and AeBSs)")
    if args.refine:
        print(zero_residual_flight(config, args.seed, args.episodes))


def zero_residual_flight(config: AeBSConfig, seed: int, n_episodes: int) -> str:
    """The residual learners' untrained start (``hint_residual_m``, docs/MODEL.md §6): every action zero, so every
    AeBS flies onto its hinted site at full speed and hovers; its deployment and episode EE and coverage."""
    flying = config.replace(site_hint="kmeans_snapped", hint_residual_m=25.0)  # any radius: the residual is 0
    result = evaluate_deployment_policy(lambda obs, env: np.zeros(env.action_space.shape, dtype=np.float32), flying,
                                        n_episodes=n_episodes, seed=seed)
    cells = []
    for key in ("deployment_ee_mbit_per_j", "episode_ee_mbit_per_j", "deployment_coverage"):
        summary = mean_confidence_interval(getattr(result, key))
        cells.append(f"{key} {summary.mean:.3f} ± {summary.half_width:.3f}")
    return "the zero residual flown onto the hinted sites (over the episodes): " + ", ".join(cells)


if __name__ == "__main__":
    main()
