"""Throughput of many environment copies: the batched ``AeBSVecEnv`` against SB3's ``DummyVecEnv``, and training on it.

Three tables, at each ``--n-envs`` (default 1, 4, 16, 64), default config (M = 10, 100 UEs, local observation):

1. **simulation alone**: env steps/s of ``BatchedAeBSSimulator.step`` + ``joint_observation`` (what a learner needs
   of a step, without SB3's info dicts), with random actions in [-1, 1];
2. **VecEnv**: env steps/s of ``AeBSVecEnv.step`` (validation, infos, auto-reset) and of
   ``DummyVecEnv([MultiAeBSJointEnv] * n)`` on the same actions;
3. **training** (``--train-steps`` > 0): env steps/s and gradient steps/s of ``build_model(algo, n_envs=n)`` with
   ``train_freq=1`` (one step of every copy) and ``gradient_steps`` = ``--gradient-steps`` per vector step, after a
   warm-up of ``learning_starts`` (excluded from the timing).

An env step is one step of one copy. The median of ``--repeats`` timings is reported. One torch thread.

Usage::

    python benchmarks/bench_vec_env.py
    python benchmarks/bench_vec_env.py --n-envs 1 64 --train-steps 0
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

from env import AeBSConfig, MultiAeBSJointEnv
from env.simulator import BatchedAeBSSimulator
from sb3_hcmix.aebs_vec_env import AeBSVecEnv
from sb3_hcmix.algorithms import build_model, merge_hyperparams, resolve_preset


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


def bench_vec(venv, n: int, config: AeBSConfig, steps: int, repeats: int) -> tuple[float, float]:
    venv.seed(0)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(64, n, 2 * config.n_aebs)).astype(np.float32)
    k = [0]

    def step() -> None:
        venv.step(actions[k[0] % 64])
        k[0] += 1

    return _median_rate(step, steps, n, repeats)


def bench_training(algo: str, config: AeBSConfig, n: int, vector_steps: int, gradient_steps: int,
                   learning_starts: int) -> tuple[float, float, float]:
    """(env steps/s, gradient steps/s, gradient steps per CPU second) of training after the warm-up."""
    hp = merge_hyperparams(resolve_preset(algo), {"learning_starts": learning_starts, "train_freq": 1,
                                                   "gradient_steps": gradient_steps})
    model = build_model(algo, config, hp, seed=0, n_envs=n, device="cpu")
    warm = max(learning_starts + n, 2 * n)
    model.learn(warm)
    updates0, steps0 = model._n_updates, model.num_timesteps
    start, start_cpu = time.perf_counter(), time.process_time()
    model.learn(vector_steps * n, reset_num_timesteps=False)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    updates = model._n_updates - updates0
    return (model.num_timesteps - steps0) / elapsed, updates / elapsed, updates / cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--steps", type=int, default=200, help="vector steps per timing of tables 1 and 2")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--train-steps", type=int, default=200, help="vector steps of training per n (0: skip)")
    parser.add_argument("--gradient-steps", type=int, default=1, help="gradient steps per vector step")
    parser.add_argument("--algo", default="vdn")
    parser.add_argument("--learning-starts", type=int, default=256)
    args = parser.parse_args()
    th.set_num_threads(1)
    config = AeBSConfig()
    print(f"# {platform.processor() or platform.machine()}, numpy {np.__version__}, torch {th.__version__}, "
          f"M={config.n_aebs}, {config.n_ues} UEs, obs_mode={config.obs_mode}")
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
    if args.train_steps > 0:
        print(f"\n{args.algo}, train_freq 1, gradient_steps {args.gradient_steps} per vector step, batch 256, "
              f"[64, 64] (the default preset otherwise), after {args.learning_starts} warm-up steps:")
        print("\n| n_envs | env steps/s | gradient steps/s | gradient steps per CPU second | env steps per gradient step |")
        print("|---|---|---|---|---|")
        for n in args.n_envs:
            env_rate, grad_rate, grad_cpu = bench_training(args.algo, config, n, args.train_steps, args.gradient_steps,
                                                           args.learning_starts)
            print(f"| {n} | {env_rate:,.0f} | {grad_rate:,.0f} | {grad_cpu:,.0f} | {env_rate / grad_rate:.0f} |",
                  flush=True)


if __name__ == "__main__":
    main()
