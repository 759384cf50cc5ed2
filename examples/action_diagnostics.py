"""How a trained run moves its AeBSs: mean |action| and the fraction of saturated actions over one episode.

    python examples/action_diagnostics.py results/compare-paper-10k/runs/default-ce4be9ec/hcmix-412d3c08/seed0

Used in an earlier version of docs/RESULTS.md (`git show 1e35589:docs/RESULTS.md`) to tell slow drift (small, persistent
actions) from bang-bang policies (saturated actions).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from env import AeBSConfig, MultiAeBSJointEnv
from experiments.algorithms import load_model
from sb3_hcmix.utils import set_torch_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path, help="a finished run directory of sb3-hcmix train/compare (joint-env algorithms)")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the episode")
    args = parser.parse_args()
    set_torch_threads(1)
    metrics = json.loads((args.run_dir / "metrics.json").read_text())
    if metrics["algo"] == "iddpg":
        parser.error("IDDPG acts per agent on the parallel env; this diagnostic reads joint-env models")
    config = AeBSConfig.from_dict(metrics["config"])
    model = load_model(metrics["algo"], str(args.run_dir / "model.zip"), device="cpu")
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=args.seed)
    magnitude, saturated = [], []
    for _ in range(config.max_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, _, info = env.step(action)
        magnitude.append(float(np.abs(action).mean()))
        saturated.append(float((np.abs(action) > 0.95).mean()))
    tenth = max(1, config.max_steps // 5)
    print(f"{metrics['algo']} seed {metrics['seed']}: mean |a| first/last {tenth} steps "
          f"{np.mean(magnitude[:tenth]):.2f} / {np.mean(magnitude[-tenth:]):.2f}; saturated (|a| > 0.95) "
          f"{np.mean(saturated[:tenth]):.2f} / {np.mean(saturated[-tenth:]):.2f}; "
          f"final deployment EE {info['hover_ee_mbit_per_j']:.2f} Mbit/J")


if __name__ == "__main__":
    main()
