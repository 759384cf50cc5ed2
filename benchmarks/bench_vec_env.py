"""Throughput of many environment copies: the batched ``AeBSVecEnv`` against SB3's ``DummyVecEnv``, and training on it.

Three tables, at each ``--n-envs`` (default 1, 4, 16, 64), default config (M = 10, 100 UEs, local observation):

1. **simulation alone**: env steps/s of ``BatchedAeBSSimulator.step`` + ``joint_observation`` (what a learner needs
   of a step, without SB3's info dicts), with random actions in [-1, 1];
2. **VecEnv**: env steps/s of ``AeBSVecEnv.step`` (validation, infos, auto-reset) and of
   ``DummyVecEnv([MultiAeBSJointEnv] * n)`` on the same actions;
3. **training** (``--train-steps`` > 0): env steps/s and gradient steps/s of ``build_model(algo, n_envs=n)`` with
   ``train_freq=1`` (one step of every copy) and ``gradient_steps`` = ``--gradient-steps`` per vector step, after a
   warm-up of ``learning_starts`` (excluded from the timing).

``--counterfactuals K ...`` adds a fourth table: the CPU time of ``AeBSVecEnv.simulate_actions`` with K actions per
copy (what ``HCMIXDDPG(counterfactual_actions=K)`` asks before every vector step) beside one step.

An env step is one step of one copy. The median of ``--repeats`` timings is reported. One torch thread.
``--breakdown`` adds where the time of one simulation step goes at the largest ``--n-envs`` (CPU time per vector
step of each stage, the fastest of ``--repeats``).

Usage::

    python benchmarks/bench_vec_env.py
    python benchmarks/bench_vec_env.py --n-envs 1 64 --train-steps 0
    python benchmarks/bench_vec_env.py --n-envs 64 --train-steps 0 --breakdown
    python benchmarks/bench_vec_env.py --n-envs 4 16 --train-steps 0 --counterfactuals 4 16 \
        --env-set site_hint='"kmeans_snapped_best"' hint_residual_m=25   # simulate_actions beside step
    python benchmarks/bench_vec_env.py --n-envs 1 16 --train-steps 0 --env-set resample_ues=true \
        site_hint='"kmeans_snapped"'      # any AeBSConfig field (value parsed as JSON)
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from env import AeBSConfig, MultiAeBSJointEnv, physics
from env import simulator as sim_mod
from env.simulator import BatchedAeBSSimulator
from env.vec_env import AeBSVecEnv
from experiments.algorithms import build_model, resolve_preset
from sb3_hcmix.presets import merge_hyperparams


def _median_rate(fn, n_steps: int, per_call: int, repeats: int) -> tuple[float, float]:
    """(median steps per wall second, median steps per CPU second): on a shared machine the second is what an idle
    core would give."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(n_steps):
            fn()
        wall.append(n_steps * per_call / (time.perf_counter() - start))
        cpu.append(n_steps * per_call / max(time.process_time() - start_cpu, 1e-9))
    return statistics.median(wall), statistics.median(cpu)


def bench_simulation(config: AeBSConfig, n: int, steps: int, repeats: int) -> tuple[float, float]:
    sim = BatchedAeBSSimulator(config, n)
    rngs = [np.random.default_rng(c) for c in range(n)]
    sim.reset(np.arange(n), rngs)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(64, n, config.n_aebs, 2))
    k = [0]

    def step() -> None:
        if sim.truncated[0]:
            sim.reset(np.arange(n), rngs)
        sim.step(actions[k[0] % 64])
        sim.joint_observation()
        k[0] += 1

    return _median_rate(step, steps, n, repeats)


def bench_breakdown(config: AeBSConfig, n: int, steps: int, repeats: int) -> list[tuple[str, float]]:
    """(stage, CPU ms per vector step) of ``BatchedAeBSSimulator.step`` + ``joint_observation`` at n copies, each
    stage timed alone on the state after one random step (the fastest of ``repeats`` runs of ``steps`` calls)."""
    sim = BatchedAeBSSimulator(config, n)
    sim.reset(np.arange(n), [np.random.default_rng(c) for c in range(n)])
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, config.n_aebs, 2))
    sim.step(actions)
    pairs, tables = sim._pairs, sim._tables
    speed = np.ones((n, config.n_aebs))
    c = physics._constants(config)
    rx = physics._received_power_w(pairs.r2_m2, sim.tx_power_w, c, pairs.work).copy()
    signal = np.maximum.reduce(rx, axis=-2)
    stages = [
        ("move and C4 (_move)", lambda: sim_mod._move(sim.aebs_xy, actions, config, tables)),
        ("(AeBS, UE) offsets, squares, r^2 (physics.pair_arrays)",
         lambda: physics.pair_arrays(sim.aebs_xy, sim.ue_xy, reuse=pairs)),
        ("  of which the offsets (matrix product)", lambda: physics._offsets_m(sim.aebs_xy, sim.ue_xy, pairs.dx_m.base)),
        ("sensing-cell UE counts (_ue_cell_counts)", lambda: sim_mod._ue_cell_counts(config, tables, pairs)),
        ("  of which the sectors (_sectors)", lambda: sim_mod._sectors(config, pairs)),
        ("physics (physics._evaluate on the pairs)",
         lambda: physics._evaluate(sim.aebs_xy, sim.ue_xy, sim.tx_power_w, config, speed, pairs)),
        ("  of which R: sqrt, arctan, 2 exp, 2 divisions (_received_power_w)",
         lambda: physics._received_power_w(pairs.r2_m2, sim.tx_power_w, c, pairs.work)),
        ("  of which the association (max + _first_argmax)",
         lambda: (np.maximum.reduce(rx, axis=-2), physics._first_argmax(rx, signal))),
        ("joint_observation (counts already taken)", sim.joint_observation),
        ("whole step + joint_observation", lambda: (sim.step(actions * 0.0), sim.joint_observation())),
    ]
    out = []
    for name, fn in stages:
        best = float("inf")
        for _ in range(repeats):
            start = time.process_time()
            for _ in range(steps):
                fn()
            best = min(best, (time.process_time() - start) / steps)
        out.append((name, best * 1e3))
    return out


def bench_vec(venv, n: int, config: AeBSConfig, steps: int, repeats: int) -> tuple[float, float]:
    venv.seed(0)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(64, n, 2 * config.n_aebs)).astype(np.float32)
    k = [0]

    def step() -> None:
        venv.step(actions[k[0] % 64])
        k[0] += 1

    return _median_rate(step, steps, n, repeats)


def bench_counterfactuals(config: AeBSConfig, n: int, k: int, steps: int, repeats: int) -> float:
    """CPU ms of one ``AeBSVecEnv.simulate_actions`` call of k joint actions per copy (what
    ``HCMIXDDPG(counterfactual_actions=k)`` asks before every vector step), the fastest of ``repeats``."""
    venv = AeBSVecEnv(config, n)
    venv.seed(0)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, k, 2 * config.n_aebs)).astype(np.float32)
    venv.simulate_actions(actions)  # builds the shadow copies once
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(steps):
            venv.simulate_actions(actions)
        best = min(best, (time.process_time() - start) / steps)
    return best * 1e3


def bench_training(algo: str, config: AeBSConfig, n: int, vector_steps: int, gradient_steps: int,
                   learning_starts: int) -> tuple[float, float, float, float]:
    """(env steps/s, gradient steps/s, gradient steps per CPU second, CPU ms of ``AeBSVecEnv.step_wait`` per vector
    step) of training after the warm-up."""
    hp = merge_hyperparams(resolve_preset(algo), {"learning_starts": learning_starts, "train_freq": 1,
                                                   "gradient_steps": gradient_steps})
    model = build_model(algo, config, hp, seed=0, n_envs=n, device="cpu")
    warm = max(learning_starts + n, 2 * n)
    model.learn(warm)
    venv = model.get_env().unwrapped  # the AeBSVecEnv under SB3's VecMonitor
    env_cpu = [0.0, 0]
    step_wait = venv.step_wait

    def timed_step_wait():
        start_step = time.process_time()
        out = step_wait()
        env_cpu[0] += time.process_time() - start_step
        env_cpu[1] += 1
        return out

    venv.step_wait = timed_step_wait
    updates0, steps0 = model._n_updates, model.num_timesteps
    start, start_cpu = time.perf_counter(), time.process_time()
    model.learn(vector_steps * n, reset_num_timesteps=False)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    updates = model._n_updates - updates0
    return ((model.num_timesteps - steps0) / elapsed, updates / elapsed, updates / cpu,
            env_cpu[0] / max(env_cpu[1], 1) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--steps", type=int, default=200, help="vector steps per timing of tables 1 and 2")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--train-steps", type=int, default=200, help="vector steps of training per n (0: skip)")
    parser.add_argument("--gradient-steps", type=int, default=1, help="gradient steps per vector step")
    parser.add_argument("--algo", default="vdn")
    parser.add_argument("--learning-starts", type=int, default=256)
    parser.add_argument("--breakdown", action="store_true", help="where a simulation step's time goes (largest n)")
    parser.add_argument("--env-set", nargs="*", default=[], metavar="FIELD=JSON", help="AeBSConfig fields")
    parser.add_argument("--counterfactuals", type=int, nargs="*", default=[], metavar="K",
                        help="also time simulate_actions with K counterfactual actions per copy")
    args = parser.parse_args()
    th.set_num_threads(1)
    from experiments.options import parse_assignments

    overrides = parse_assignments(args.env_set)
    config = AeBSConfig.from_dict(overrides)
    print(f"# {platform.processor() or platform.machine()}, numpy {np.__version__}, torch {th.__version__}, "
          f"M={config.n_aebs}, {config.n_ues} UEs, obs_mode={config.obs_mode}"
          + "".join(f", {k}={v!r}" for k, v in overrides.items()))
    print(f"# load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; env steps per wall second (per CPU "
          "second in brackets)")
    print("\n| n_envs | simulation alone (env steps/s) | AeBSVecEnv (env steps/s) | DummyVecEnv (env steps/s) |")
    print("|---|---|---|---|")
    for n in args.n_envs:
        sim = bench_simulation(config, n, args.steps, args.repeats)
        batched = bench_vec(AeBSVecEnv(config, n), n, config, args.steps, args.repeats)
        dummy_steps = max(10, args.steps // max(1, n // 4))  # the slow baseline: fewer steps at large n
        dummy = bench_vec(DummyVecEnv([lambda: MultiAeBSJointEnv(config) for _ in range(n)]), n, config,
                          dummy_steps, args.repeats)
        cells = " | ".join(f"{wall:,.0f} ({cpu:,.0f})" for wall, cpu in (sim, batched, dummy))
        print(f"| {n} | {cells} |", flush=True)
    if args.breakdown:
        n = max(args.n_envs)
        print(f"\nwhere the time of one simulation step goes at n_envs = {n} (CPU ms per vector step, fastest of "
              f"{args.repeats}; each stage timed alone):\n")
        print("| stage | CPU ms |")
        print("|---|---|")
        for name, ms in bench_breakdown(config, n, args.steps, args.repeats):
            print(f"| {name} | {ms:.3f} |")
    if args.counterfactuals:
        ks = args.counterfactuals
        print("\nsimulate_actions (counterfactual_actions=k): CPU ms per vector step, fastest of "
              f"{args.repeats}, beside one AeBSVecEnv.step\n")
        print("| n_envs | step | " + " | ".join(f"k = {k}" for k in ks) + " |")
        print("|---|---|" + "---|" * len(ks))
        for n in args.n_envs:
            step_ms = 1e3 / bench_vec(AeBSVecEnv(config, n), n, config, args.steps, args.repeats)[1] * n
            cells = " | ".join(f"{bench_counterfactuals(config, n, k, args.steps, args.repeats):.2f}" for k in ks)
            print(f"| {n} | {step_ms:.2f} | {cells} |", flush=True)
    if args.train_steps > 0:
        print(f"\n{args.algo}, train_freq 1, gradient_steps {args.gradient_steps} per vector step, batch 256, "
              f"[64, 64] (the default preset otherwise), after {args.learning_starts} warm-up steps:")
        print("\n| n_envs | env steps/s | gradient steps/s | gradient steps per CPU second | env steps per gradient step "
              "| AeBSVecEnv step, CPU ms per vector step |")
        print("|---|---|---|---|---|---|")
        for n in args.n_envs:
            env_rate, grad_rate, grad_cpu, env_ms = bench_training(args.algo, config, n, args.train_steps,
                                                                   args.gradient_steps, args.learning_starts)
            print(f"| {n} | {env_rate:,.0f} | {grad_rate:,.0f} | {grad_cpu:,.0f} | {env_rate / grad_rate:.0f} "
                  f"| {env_ms:.2f} |", flush=True)


if __name__ == "__main__":
    main()
