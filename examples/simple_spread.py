"""HCMIX/QMIX/VDN-DDPG (and stock joint DDPG/TD3) on mpe2's simple_spread_v4, an environment nobody here wrote.

The PettingZoo env goes through :class:`sb3_hcmix.wrappers.ParallelJointEnv`; each learner is scored on 20
deterministic episodes with fixed reset seeds, next to the random and the zero-action policies on the same episodes
(the zero action, 0 in [-1, 1], is 0.5 in mpe2's [0, 1] action space: no net force). Needs ``pip install mpe2`` (the
``[mpe]`` extra, Python >= 3.11)::

    python examples/simple_spread.py --algo vdn --steps 4000 --seeds 0 1 2 3 4
    python examples/simple_spread.py --algo vdn --set tau=0.005        # any constructor argument
"""

from __future__ import annotations

import argparse
import ast
import time

import numpy as np
import torch

from sb3_hcmix.wrappers import ParallelJointEnv

EVAL_SEEDS = range(10_000, 10_020)


def make_env() -> ParallelJointEnv:
    from mpe2 import simple_spread_v4

    return ParallelJointEnv(simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25))


def episode_returns(policy, env: ParallelJointEnv, rng: np.random.Generator) -> np.ndarray:
    """Undiscounted team returns of ``policy(obs, rng)`` on the episodes reset with :data:`EVAL_SEEDS`."""
    returns = []
    for seed in EVAL_SEEDS:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs, rng))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return np.array(returns)


def build(algo: str, env: ParallelJointEnv, seed: int, overrides: dict | None = None):
    from stable_baselines3 import DDPG, TD3

    from sb3_hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG

    common = dict(seed=seed, learning_starts=500, policy_kwargs=dict(net_arch=[64, 64]), **(overrides or {}))
    classes = {"hcmix": HCMIXDDPG, "qmix": QMIXDDPG, "vdn": VDNDDPG, "ddpg": DDPG, "td3": TD3}
    return classes[algo]("MlpPolicy", env, **common)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=("hcmix", "qmix", "vdn", "ddpg", "td3"), default="vdn")
    parser.add_argument("--steps", type=int, default=4_000, help="environment steps per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="constructor arguments (Python literals), e.g. tau=0.005 max_grad_norm=None")
    args = parser.parse_args()
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        try:
            overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[key] = value
    torch.set_num_threads(1)  # the library leaves torch's threads alone; one is fastest for these small networks

    env = make_env()
    n = env.action_space.shape[0]
    random_ret = episode_returns(lambda obs, rng: rng.uniform(-1.0, 1.0, n), env, np.random.default_rng(0))
    zero_ret = episode_returns(lambda obs, rng: np.zeros(n), env, np.random.default_rng(0))
    print(f"references on {len(EVAL_SEEDS)} episodes: random {random_ret.mean():.2f}, zero action {zero_ret.mean():.2f}")
    means = []
    for seed in args.seeds:
        start = time.perf_counter()
        model = build(args.algo, make_env(), seed, overrides).learn(args.steps)
        ret = episode_returns(lambda obs, rng, m=model: m.predict(obs, deterministic=True)[0], env, np.random.default_rng(0))
        means.append(ret.mean())
        print(f"{args.algo} seed {seed}: {args.steps} steps, return {ret.mean():.2f} ({time.perf_counter() - start:.0f} s)",
              flush=True)
    m = np.array(means)
    half = 2.776 * m.std(ddof=1) / np.sqrt(len(m)) if len(m) == 5 else float("nan")  # t(0.975, 4)
    print(f"{args.algo} {overrides or ''} mean over {len(m)} seeds: {m.mean():.2f} (95% CI ±{half:.2f}); "
          f"random {random_ret.mean():.2f}, zero action {zero_ret.mean():.2f}")


if __name__ == "__main__":
    main()
