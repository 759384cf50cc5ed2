"""What each AeBS's marginal contribution (``env.credit.marginal_contributions``) costs beside the step's own
physics call: one ``evaluate_deployment`` of the layout against the M counterfactual layouts of M - 1 AeBSs.

    python benchmarks/bench_credit.py            # M = 10 / 100 UEs and M = 14 / 200, 1 and 16 layouts per call

Prints a markdown table of the median thread-CPU time per call (``time.thread_time_ns``, less sensitive to other
processes than wall time) and the ratio of the two; the table in docs/BENCHMARKS.md came from this command.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from env import AeBSConfig
from env.credit import marginal_contributions
from env.physics import evaluate_deployment


def median_us(fn, args: tuple, repeats: int) -> float:
    fn(*args)  # warm the config caches
    times = []
    for _ in range(repeats):
        t0 = time.thread_time_ns()
        fn(*args)
        times.append(time.thread_time_ns() - t0)
    return statistics.median(times) / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}; median thread-CPU µs per call, "
          f"{args.repeats} calls\n")
    print("| M / UEs | layouts per call | evaluate_deployment (µs) | marginal_contributions (µs) | ratio |")
    print("|---|---|---|---|---|")
    for m, n_ues in ((10, 100), (14, 200)):
        cfg = AeBSConfig(n_aebs=m, n_ues=n_ues)
        rng = np.random.default_rng(0)
        ue = rng.uniform(0, cfg.area_m, (n_ues, 2))
        for batch in (1, 16):
            aebs = rng.uniform(0, cfg.area_m, (batch, m, 2))
            if batch == 1:
                aebs = aebs[0]
            call = (aebs, ue, np.full(aebs.shape[:-1], 2.0), cfg)
            base = median_us(evaluate_deployment, call, args.repeats)
            credit = median_us(marginal_contributions, call, args.repeats)
            print(f"| {m} / {n_ues} | {batch} | {base:,.0f} | {credit:,.0f} | {credit / base:.1f}x |")


if __name__ == "__main__":
    main()
