"""The CPU seconds of one fixed training under the checkout on PYTHONPATH: is a slower run the code or the machine?

HCMIX-DDPG at the ``long`` preset on 16 copies (the paper budget's settings, with warm-up at 500 steps): 1,000 env
steps to warm up, then 3,000 timed. Run it with each checkout in turn on the same machine, at the same load:

    git worktree add /tmp/old <commit>
    PYTHONPATH=/tmp/old python benchmarks/bench_checkouts.py old
    PYTHONPATH=. python benchmarks/bench_checkouts.py new

It imports the registry from where either layout keeps it (``experiments.algorithms``, or ``sb3_hcmix.algorithms``
before 2026-12-22).
"""

from __future__ import annotations

import sys
import time

import torch

from env import AeBSConfig

try:
    from experiments.algorithms import build_model, resolve_preset
except ImportError:  # checkouts before the registry moved to the application
    from sb3_hcmix.algorithms import build_model, resolve_preset


def main() -> None:
    torch.set_num_threads(1)
    label = sys.argv[1] if len(sys.argv) > 1 else "this checkout"
    hp = resolve_preset("hcmix", "long")
    hp["learning_starts"] = 500
    model = build_model("hcmix", AeBSConfig(), hp, seed=0, n_envs=16)
    model.learn(1000)
    c0, t0 = time.process_time(), time.perf_counter()
    model.learn(3000, reset_num_timesteps=False)
    print(f"| {label} | {time.process_time() - c0:.2f} CPU s | {time.perf_counter() - t0:.2f} wall s |")


if __name__ == "__main__":
    main()
