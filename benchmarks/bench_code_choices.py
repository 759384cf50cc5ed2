"""The measurements behind three implementation choices that the code cites (docs/BENCHMARKS.md, "Code choices").

- one torch thread vs two for an HCMIX-DDPG gradient step (the command lines and workers set one);
- fused Adam vs torch's default Adam on CPU (a loop over the tensors), in the step and alone (``HCMIXPolicy`` asks
  for ``fused=True``);
- ``HCMIXPolicy.set_training_mode`` (cached flat module list) vs ``nn.Module.train`` over the policy.

Prints a table of median wall and CPU times. Usage::

    python benchmarks/bench_code_choices.py [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch as th
from stable_baselines3.common.env_util import make_vec_env

from env import AeBSConfig, MultiAeBSJointEnv
from sb3_hcmix import HCMIXDDPG


def _model(optimizer_kwargs: dict | None = None) -> HCMIXDDPG:
    env = make_vec_env(MultiAeBSJointEnv, n_envs=1, seed=0, env_kwargs={"config": AeBSConfig()})
    policy_kwargs = {} if optimizer_kwargs is None else {"optimizer_kwargs": optimizer_kwargs}
    model = HCMIXDDPG("MlpPolicy", env, learning_starts=300, batch_size=256, seed=0, device="cpu",
                      policy_kwargs=policy_kwargs)
    model.learn(300)  # fills the buffer; no gradient step yet
    return model


def _time(fn, repeats: int) -> tuple[float, float]:
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="gradient steps per timing (default 200)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per case, median reported (default 5)")
    args = parser.parse_args()
    rows = []
    for threads in (1, 2):
        th.set_num_threads(threads)
        model = _model()
        wall, cpu = _time(lambda m=model: m.train(gradient_steps=args.steps, batch_size=256), args.repeats)
        rows.append((f"train step, {threads} torch thread(s), fused Adam", wall / args.steps * 1e3,
                     cpu / args.steps * 1e3))
    th.set_num_threads(1)
    model = _model({"fused": False})  # torch's default implementation on CPU: a loop over the tensors
    wall, cpu = _time(lambda: model.train(gradient_steps=args.steps, batch_size=256), args.repeats)
    rows.append(("train step, 1 torch thread, default Adam", wall / args.steps * 1e3, cpu / args.steps * 1e3))
    for fused in (True, False):  # the optimizer steps alone (actor and critic/mixer), gradients in place
        pol = _model({"fused": fused}).policy
        for param in pol.parameters():
            param.grad = th.zeros_like(param) if param.requires_grad else None

        def steps(p=pol) -> None:
            for _ in range(args.steps):
                p.actor.optimizer.step()
                p.critic.optimizer.step()

        wall, cpu = _time(steps, args.repeats)
        rows.append((f"Adam steps alone (actor + critic), {'fused' if fused else 'default (per-tensor loop)'}",
                     wall / args.steps * 1e3, cpu / args.steps * 1e3))
    policy = _model().policy
    n = 1000

    def cached() -> None:
        for _ in range(n):
            policy.set_training_mode(True)
            policy.set_training_mode(False)

    def module_train() -> None:
        for _ in range(n):
            th.nn.Module.train(policy, True)
            th.nn.Module.train(policy, False)

    for name, fn in (("set_training_mode x2 (cached list)", cached), ("nn.Module.train x2", module_train)):
        wall, cpu = _time(fn, args.repeats)
        rows.append((name, wall / n * 1e3, cpu / n * 1e3))
    print(f"load average {os.getloadavg()[0]:.1f}; HCMIX-DDPG, default config (M=10, 100 UEs), batch 256")
    print(f"{'case':<55} {'wall ms':>9} {'CPU ms':>9}")
    for name, wall, cpu in rows:
        print(f"{name:<55} {wall:>9.3f} {cpu:>9.3f}")


if __name__ == "__main__":
    main()
