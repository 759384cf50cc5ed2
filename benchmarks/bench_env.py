"""Speed of the multi-AeBS environment on one core, against a plain numpy reading of docs/MODEL.md §1.

Run on one pinned core (the numbers are per core; numpy does not thread these element-wise ops anyway):

    taskset -c 0 python benchmarks/bench_env.py            # or: python benchmarks/bench_env.py --cpu 0
    taskset -c 0 python benchmarks/bench_env.py --obs-mode paper   # the env rows with the paper's observation

It prints a markdown table for M = 10 AeBSs / 100 UEs and M = 14 / 200:

* joint-env step: median µs of ``MultiAeBSJointEnv.step`` (physics included), random actions in [-1, 1],
  reset at truncation (the reset is not timed);
* parallel-env step: the same through ``MultiAeBSParallelEnv.step`` (dict actions built outside the timing);
* ``evaluate_deployment``, one layout per call: layouts/s (1 / median call time);
* ``evaluate_deployment``, a batch of 1,024 layouts per call: layouts/s (1024 / median call time).

The "baseline" column is :func:`baseline_evaluate` below, an unoptimised numpy transcription of the spec
(dB path loss through log10 / atan2 / 10**, argmax association, explicit eta), measured in the same run. For the
two env rows the baseline is the same env with its physics call swapped for the baseline evaluator.
Times are wall-clock medians; the CPU-time medians of the same calls (``time.thread_time_ns``) are printed too,
since they are less sensitive to other processes sharing the core. Targets (issue): joint step <= 100 µs median at
M = 10 / 100 UEs, batch >= 30,000 layouts/s.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from collections.abc import Callable

import numpy as np

import env.physics as physics
from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv, qos
from env.physics import DeploymentMetrics, evaluate_deployment

CASES = ((10, 100), (14, 200))
BATCH = 1024
TARGET_STEP_US = 100.0
TARGET_BATCH_PER_S = 30_000.0


# ============================================================================================== baseline
def baseline_evaluate(aebs_xy, ue_xy, tx_power_w, config: AeBSConfig, speed_mps=None, pairs=None) -> DeploymentMetrics:
    """docs/MODEL.md §1, Eqs. (1)–(12), written plainly: one numpy expression per equation, no folding (``pairs``,
    the env's shared (AeBS, UE) arrays, is ignored: the baseline computes its own geometry)."""
    aebs_xy, ue_xy = np.asarray(aebs_xy, float), np.asarray(ue_xy, float)
    tx = np.asarray(tx_power_w, float)
    alpha, beta, eta_los_db, eta_nlos_db = config.los_params
    # geometry
    dx = aebs_xy[..., :, None, 0] - ue_xy[..., None, :, 0]
    dy = aebs_xy[..., :, None, 1] - ue_xy[..., None, :, 1]
    r = np.sqrt(dx**2 + dy**2)
    h = config.altitude_m - config.ue_height_m
    d = np.sqrt(r**2 + h**2)
    # Eqs. (1)-(4): FSPL, LoS probability with theta in degrees, mean path loss averaged in dB
    fspl_db = 20.0 * np.log10(4.0 * np.pi * config.carrier_freq_hz * d / config.speed_of_light_mps)
    theta_deg = np.degrees(np.arctan2(h, r))
    p_los = 1.0 / (1.0 + alpha * np.exp(-beta * (theta_deg - alpha)))
    loss_db = fspl_db + p_los * eta_los_db + (1.0 - p_los) * eta_nlos_db
    # received power
    gains = 10.0 ** ((config.gain_tx_dbi + config.gain_rx_dbi) / 10.0)
    rx = tx[..., :, None] * gains * 10.0 ** (-loss_db / 10.0)  # (..., M, U)
    n_aebs = rx.shape[-2]
    # Eq. (5): association = strongest signal, SINR against every other AeBS
    association = np.argmax(rx, axis=-2)
    signal = np.take_along_axis(rx, association[..., None, :], axis=-2)[..., 0, :]
    ues_per_aebs = np.sum(association[..., None, :] == np.arange(n_aebs)[:, None], axis=-1)
    if config.idle_aebs_transmit:
        interference = rx.sum(axis=-2) - signal
    else:
        interference = (rx * (ues_per_aebs > 0)[..., :, None]).sum(axis=-2) - signal
    noise_w = 10.0 ** ((-174.0 + 10.0 * np.log10(config.bandwidth_hz) + config.noise_figure_db - 30.0) / 10.0)
    sinr = signal / (np.maximum(interference, 0.0) + noise_w)
    # Eqs. (6)-(8): resource share, per-UE rate, capacity
    n_serving = np.take_along_axis(ues_per_aebs, association, axis=-1)
    if config.eta_mode == "corrected":
        eta = np.minimum(1.0, config.n_beams / n_serving)
    else:
        eta = np.where(config.n_beams <= n_serving, 1.0, config.n_beams / n_serving)
    ue_rate = eta * (1.0 - config.pilot_ratio) * config.bandwidth_hz * np.log2(1.0 + sinr)
    capacity = ue_rate.sum(axis=-1)
    # Eq. (10): communication power
    if config.pc_mode == "per_ue":
        comm = (ues_per_aebs * tx).sum(axis=-1)
    elif config.pc_mode == "active_beams":
        comm = (np.minimum(ues_per_aebs, config.n_beams) * tx).sum(axis=-1)
    else:
        comm = (np.ones_like(ues_per_aebs) * tx).sum(axis=-1)
    # Eq. (9): propulsion power, printed form
    v = np.zeros(rx.shape[:-2] + (n_aebs,)) if speed_mps is None else np.asarray(speed_mps, float)
    p0, p1, ut, v0 = config.blade_profile_power_w, config.induced_power_w, config.tip_speed_mps, config.mean_induced_speed_mps
    induced = p1 * np.sqrt(np.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v**2 / (2.0 * v0**2))
    parasite = 0.5 * config.fuselage_drag_ratio * config.air_density_kg_m3 * config.rotor_solidity
    parasite = parasite * config.rotor_disc_area_m2 * v**3
    propulsion = (p0 * (1.0 + 3.0 * v**2 / ut**2) + induced + parasite).sum(axis=-1)
    # Eqs. (11)-(12)
    total = comm + propulsion
    return DeploymentMetrics(
        capacity_bps=capacity, comm_power_w=comm, propulsion_power_w=propulsion, total_power_w=total,
        energy_efficiency=capacity / total, association=association, sinr=sinr, ues_per_aebs=ues_per_aebs,
        ue_rate_bps=ue_rate, coverage=qos.coverage(ue_rate, config.min_rate_bps), jain_index=qos.jain_index(ue_rate),
        median_rate_bps=np.quantile(ue_rate, 0.5, axis=-1), p5_rate_bps=np.quantile(ue_rate, 0.05, axis=-1),
        rate_shortfall=qos.rate_shortfall(ue_rate, config.min_rate_bps),
    )


class baseline_physics:
    """Context manager: the envs' physics call (``env.physics._evaluate``) runs the baseline evaluator."""

    def __enter__(self):
        self._saved = physics._evaluate
        physics._evaluate = baseline_evaluate
        return self

    def __exit__(self, *exc):
        physics._evaluate = self._saved


# ============================================================================================== timing
def _median_us(samples_wall: list[int], samples_cpu: list[int]) -> tuple[float, float]:
    return float(np.median(samples_wall)) / 1e3, float(np.median(samples_cpu)) / 1e3


def time_calls(fn: Callable[[int], object], n: int, warmup: int) -> tuple[float, float]:
    """Median (wall µs, CPU µs) of ``fn(i)`` over n calls after ``warmup`` untimed ones."""
    for i in range(warmup):
        fn(i)
    wall, cpu = [], []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for i in range(n):
        c0, t0 = cpu_clock(), clock()
        fn(i)
        t1, c1 = clock(), cpu_clock()
        wall.append(t1 - t0)
        cpu.append(c1 - c0)
    return _median_us(wall, cpu)


def bench_joint_step(cfg: AeBSConfig, n: int) -> tuple[float, float]:
    env = MultiAeBSJointEnv(cfg)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (n + 500, 2 * cfg.n_aebs)).astype(np.float32)
    wall, cpu = [], []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for i, act in enumerate(actions):
        c0, t0 = cpu_clock(), clock()
        truncated = env.step(act)[3]
        t1, c1 = clock(), cpu_clock()
        if i >= 500:  # warm-up
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
        if truncated:
            env.reset()
    return _median_us(wall, cpu)


def bench_parallel_step(cfg: AeBSConfig, n: int) -> tuple[float, float]:
    env = MultiAeBSParallelEnv(cfg)
    env.reset(seed=0)
    raw = np.random.default_rng(1).uniform(-1.0, 1.0, (n + 500, cfg.n_aebs, 2)).astype(np.float32)
    actions = [{a: row[i] for i, a in enumerate(env.possible_agents)} for row in raw]
    wall, cpu = [], []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for i, act in enumerate(actions):
        c0, t0 = cpu_clock(), clock()
        env.step(act)
        t1, c1 = clock(), cpu_clock()
        if i >= 500:
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
        if not env.agents:
            env.reset()
    return _median_us(wall, cpu)


def bench_single(evaluate: Callable, cfg: AeBSConfig, xy, ue, tx, n: int) -> tuple[float, float]:
    """One layout per call, cycling through the batch's layouts."""
    return time_calls(lambda i: evaluate(xy[i % len(xy)], ue, tx[i % len(xy)], cfg), n, warmup=min(200, n))


def bench_batch(evaluate: Callable, cfg: AeBSConfig, xy, ue, tx, n: int) -> tuple[float, float]:
    """All the batch's layouts in one call."""
    return time_calls(lambda i: evaluate(xy, ue, tx, cfg), n, warmup=2)


def layouts(cfg: AeBSConfig, n: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ue = rng.uniform(0.0, cfg.area_m, (cfg.n_ues, 2))
    xy = rng.uniform(0.0, cfg.area_m, (n, cfg.n_aebs, 2))
    tx = np.maximum(rng.normal(cfg.tx_power_mean_w, cfg.tx_power_std_w, (n, cfg.n_aebs)), cfg.tx_power_min_w)
    return xy, ue, tx


def check_agreement(cfg: AeBSConfig) -> float:
    """Largest relative EE difference between the env's physics and the baseline over 256 layouts."""
    xy, ue, tx = layouts(cfg, 256, seed=3)
    speed = np.random.default_rng(4).uniform(0.0, 60.0, tx.shape)
    ours = evaluate_deployment(xy, ue, tx, cfg, speed_mps=speed)
    base = baseline_evaluate(xy, ue, tx, cfg, speed_mps=speed)
    if not np.array_equal(ours.association, base.association):
        raise AssertionError("association differs from the baseline")
    return float(np.max(np.abs(ours.energy_efficiency / base.energy_efficiency - 1.0)))


# ============================================================================================== main
def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cpu", type=int, default=None, help="pin this process to one CPU (like taskset -c N)")
    parser.add_argument("--steps", type=int, default=5000, help="timed env steps per case")
    parser.add_argument("--calls", type=int, default=3000, help="timed single-layout evaluations per case")
    parser.add_argument("--batches", type=int, default=30, help="timed 1,024-layout batches per case")
    parser.add_argument("--obs-mode", choices=("local", "paper"), default="local",
                        help="observation of the env rows (default: local, AeBSConfig's default; the paper mode "
                             "has no sensing counts)")
    args = parser.parse_args(argv)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []

    results: dict[tuple[int, int], dict[str, tuple[float, float]]] = {}
    for m, u in CASES:
        cfg = AeBSConfig(n_aebs=m, n_ues=u, obs_mode=args.obs_mode)
        xy, ue, tx = layouts(cfg, BATCH)
        row: dict[str, tuple[float, float]] = {}
        row["rel_diff"] = (check_agreement(cfg), 0.0)
        row["joint"] = bench_joint_step(cfg, args.steps)
        row["parallel"] = bench_parallel_step(cfg, args.steps)
        row["single"] = bench_single(evaluate_deployment, cfg, xy, ue, tx, args.calls)
        row["batch"] = bench_batch(evaluate_deployment, cfg, xy, ue, tx, args.batches)
        with baseline_physics():
            row["joint_base"] = bench_joint_step(cfg, args.steps // 2)
            row["parallel_base"] = bench_parallel_step(cfg, args.steps // 2)
        row["single_base"] = bench_single(baseline_evaluate, cfg, xy, ue, tx, args.calls // 2)
        row["batch_base"] = bench_batch(baseline_evaluate, cfg, xy, ue, tx, max(5, args.batches // 3))
        results[(m, u)] = row

    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"obs_mode={args.obs_mode}, CPU affinity {affinity}, load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    print("| case | measure | env | baseline | speed-up | env (CPU time) | baseline (CPU time) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for (m, u), row in results.items():
        case = f"M={m}, {u} UEs"
        for key, label in (("joint", "joint-env step, median µs"), ("parallel", "parallel-env step, median µs")):
            (w, c), (wb, cb) = row[key], row[key + "_base"]
            print(f"| {case} | {label} | {w:.1f} | {wb:.1f} | {wb / w:.2f}x | {c:.1f} | {cb:.1f} |")
        for key, label, n in (("single", "evaluate_deployment, 1 layout/call, layouts/s", 1),
                              ("batch", f"evaluate_deployment, {BATCH} layouts/call, layouts/s", BATCH)):
            (w, c), (wb, cb) = row[key], row[key + "_base"]
            w, c, wb, cb = (n / (us * 1e-6) for us in (w, c, wb, cb))
            print(f"| {case} | {label} | {w:,.0f} | {wb:,.0f} | {w / wb:.2f}x | {c:,.0f} | {cb:,.0f} |")
    print()
    for (m, u), row in results.items():
        print(f"M={m}, {u} UEs: largest relative EE difference env vs baseline = {row['rel_diff'][0]:.1e}")
    step_us = results[(10, 100)]["joint"][0]
    batch_rate = BATCH / (results[(10, 100)]["batch"][0] * 1e-6)
    print(f"target joint step <= {TARGET_STEP_US:.0f} µs at M=10/100 UEs: {step_us:.1f} µs "
          f"({'met' if step_us <= TARGET_STEP_US else 'NOT met'})")
    print(f"target batch >= {TARGET_BATCH_PER_S:,.0f} layouts/s at M=10/100 UEs: {batch_rate:,.0f} layouts/s "
          f"({'met' if batch_rate >= TARGET_BATCH_PER_S else 'NOT met'})")
    if not math.isfinite(step_us):
        raise RuntimeError("no timing")
    return results


if __name__ == "__main__":
    main()
