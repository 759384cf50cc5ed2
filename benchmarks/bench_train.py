"""Training throughput of HCMIX/QMIX/VDN-DDPG against stock SB3 DDPG (and IDDPG) on the multi-AeBS env.

Env steps per second *while training* (train_freq 1, gradient_steps 1, batch 256, net [64, 64], one torch thread),
measured side by side in one process: the algorithms take turns in several rounds (rotating the order), so a
change in machine load hits all of them alike; the table reports the median over rounds. Peak memory is measured
per algorithm in a fresh subprocess (peak ``ru_maxrss``, RSS growth while building and training, and the sizes of
the torch state and the replay buffer), because one process's peak cannot be split between models.

Usage::

    python benchmarks/bench_train.py                      # M = 10, 100 UEs, 4 rounds of 300 steps
    python benchmarks/bench_train.py --steps 1000 --rounds 6 --algos hcmix ddpg
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import resource
import statistics
import sys
import time
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DDPG
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from env import AeBSConfig, MultiAeBSJointEnv, MultiAeBSParallelEnv
from sb3_hcmix import HCMIXDDPG
from sb3_hcmix.iddpg import make_iddpg
from sb3_hcmix.layout import as_joint_layout
from sb3_hcmix.utils import set_torch_threads

ALGOS = ("hcmix", "qmix", "vdn", "ddpg", "iddpg")
NAMES = {
    "hcmix": "HCMIX-DDPG",
    "qmix": "QMIX-DDPG",
    "vdn": "VDN-DDPG",
    "ddpg": "DDPG (stock SB3, joint env)",
    "iddpg": "IDDPG (shared DDPG, SuperSuit)",
}
MIXERS = {"hcmix": "hgcn", "qmix": "qmix", "vdn": "vdn"}


def build(algo: str, config: AeBSConfig, args: argparse.Namespace) -> tuple[BaseAlgorithm, int]:
    """The model and how many ``num_timesteps`` one joint env step counts for it."""
    common: dict[str, Any] = dict(
        buffer_size=args.buffer_size,
        batch_size=args.batch_size,
        train_freq=1,
        gradient_steps=1,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[64, 64]),
    )
    if algo in MIXERS:
        model = HCMIXDDPG(
            "MlpPolicy",
            MultiAeBSJointEnv(config),
            mixer=MIXERS[algo],
            learning_starts=args.warmup,
            action_noise_sigma=0.1,
            **common,
        )
        return model, 1
    if algo == "ddpg":
        env = MultiAeBSJointEnv(config)
        dim = env.action_space.shape[0]
        noise = NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))
        return DDPG("MlpPolicy", env, learning_starts=args.warmup, action_noise=noise, **common), 1
    if algo == "iddpg":
        # one vector slot per agent: a joint env step is n_aebs SB3 timesteps
        kwargs = {k: v for k, v in common.items() if k != "seed"}
        model = make_iddpg(MultiAeBSParallelEnv(config), n_copies=1, seed=0, learning_starts=args.warmup * config.n_aebs, **kwargs)
        return model, config.n_aebs
    raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")


def n_params(model: BaseAlgorithm) -> int:
    """Trainable parameters of the online networks (targets excluded)."""
    policy = model.policy
    modules = [policy.actor, policy.critic] if hasattr(policy, "critic") else [policy]
    seen: set[int] = set()
    total = 0
    for module in modules:
        for p in module.parameters():
            if id(p) not in seen:
                seen.add(id(p))
                total += p.numel()
    return total


def env_only_rate(config: AeBSConfig, steps: int) -> float:
    """Random-action env steps per second (the ceiling every algorithm shares)."""
    env = MultiAeBSJointEnv(config)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def network_floor_ms(config: AeBSConfig, batch_size: int, hidden: int = 64, repeats: int = 200) -> float:
    """A lower bound on one HCMIX/QMIX/VDN-DDPG train step: only the dense products and ReLUs of its per-agent
    networks (no mixer, no optimizer, no replay sampling, no autograd), in ms (median).

    One train step evaluates a [hidden, hidden] ReLU MLP on n * batch rows five times (target actor, target critic,
    critic, actor, critic again for the actor loss) and backpropagates through three of them: critic loss (weight
    gradients), actor loss through the critic (input gradients), actor (weight gradients). Written here as bare
    matrix products on the same shapes, so what the step costs beyond this is the mixer and the framework.
    """
    gen = th.Generator().manual_seed(0)
    rows = config.n_aebs * batch_size
    layout = as_joint_layout(MultiAeBSJointEnv(config).joint_layout)  # the env holds the mapping of its sizes
    obs_dim, act_dim = layout.agent_obs_dim, layout.agent_action_dim

    def mlp(in_dim: int, out_dim: int) -> list[th.Tensor]:
        dims = [in_dim, hidden, hidden, out_dim]
        return [th.randn(a, b, generator=gen) / a**0.5 for a, b in zip(dims[:-1], dims[1:])]

    actor, actor_target = mlp(obs_dim, act_dim), mlp(obs_dim, act_dim)
    critic, critic_target = mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)
    obs, next_obs = th.randn(rows, obs_dim, generator=gen), th.randn(rows, obs_dim, generator=gen)
    actions, grad_q = th.randn(rows, act_dim, generator=gen), th.randn(rows, 1, generator=gen)

    def forward(x: th.Tensor, w: list[th.Tensor]) -> tuple[th.Tensor, tuple[th.Tensor, ...]]:
        h1 = (x @ w[0]).relu_()
        h2 = (h1 @ w[1]).relu_()
        return h2 @ w[2], (x, h1, h2)

    def backward(g: th.Tensor, w: list[th.Tensor], acts: tuple[th.Tensor, ...], weight_grads: bool,
                 input_grad: bool) -> th.Tensor | None:
        for layer in (2, 1, 0):
            layer_input = acts[layer]  # x, then the ReLU outputs h1, h2
            if weight_grads:
                layer_input.t() @ g
            if layer > 0:
                g = th.ops.aten.threshold_backward(g @ w[layer].t(), layer_input, 0.0)
        return g @ w[0].t() if input_grad else None

    def step() -> None:
        next_actions, _ = forward(next_obs, actor_target)
        forward(th.cat([next_obs, next_actions.tanh()], 1), critic_target)
        _, acts = forward(th.cat([obs, actions], 1), critic)
        backward(grad_q, critic, acts, weight_grads=True, input_grad=False)
        policy_actions, actor_acts = forward(obs, actor)
        _, acts = forward(th.cat([obs, policy_actions.tanh()], 1), critic)
        grad_in = backward(grad_q, critic, acts, weight_grads=False, input_grad=True)
        backward(grad_in[:, obs_dim:].contiguous(), actor, actor_acts, weight_grads=True, input_grad=False)

    for _ in range(20):
        step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def _current_rss_mib() -> float:
    """Resident set size now (Linux ``/proc``), or the peak where that is unavailable."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return _peak_rss_mib()


def _peak_rss_mib() -> float:
    scale = 1024.0 if sys.platform != "darwin" else 1024.0 * 1024.0  # ru_maxrss: KiB on Linux, bytes on macOS
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / scale


def state_mib(model: BaseAlgorithm) -> tuple[float, float]:
    """(networks + targets + optimizer states, replay buffer as allocated) in MiB."""
    tensors = list(model.policy.state_dict().values())
    for name in ("actor", "critic"):
        optimizer = getattr(getattr(model.policy, name, None), "optimizer", None)
        if optimizer is None:
            continue
        for state in optimizer.state.values():
            tensors.extend(v for v in state.values() if isinstance(v, th.Tensor))
    torch_bytes = sum(t.numel() * t.element_size() for t in tensors)
    buffer = model.replay_buffer
    buffer_bytes = sum(
        getattr(buffer, n).nbytes
        for n in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
        if getattr(buffer, n, None) is not None
    )
    return torch_bytes / 2**20, buffer_bytes / 2**20


def _memory_worker(algo: str, config: AeBSConfig, args: argparse.Namespace, queue: mp.Queue) -> None:
    set_torch_threads(1)
    base = _current_rss_mib()
    model, per_step = build(algo, config, args)
    model.learn((args.warmup + args.steps) * per_step)
    queue.put((_peak_rss_mib(), _current_rss_mib() - base, *state_mib(model)))


def memory_mib(algo: str, config: AeBSConfig, args: argparse.Namespace) -> tuple[float, float, float, float]:
    """Memory of a fresh process that builds and trains ``algo`` for warm-up + one round of steps, in MiB.

    :return: (peak RSS of the process, RSS growth from building and training the model, torch state
        (networks, targets, Adam moments), replay buffer as allocated (SB3 allocates it whole; pages fill as used)).
    """
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_memory_worker, args=(algo, config, args, queue))
    proc.start()
    result = queue.get()
    proc.join()
    return result


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="measured env steps per algorithm per round")
    parser.add_argument("--rounds", type=int, default=4, help="measurement rounds (algorithms take turns)")
    parser.add_argument("--warmup", type=int, default=500, help="random warm-up steps (learning_starts)")
    parser.add_argument("--n-aebs", type=int, default=10)
    parser.add_argument("--n-ues", type=int, default=100)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--buffer-size", type=int, default=100_000)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--no-memory", action="store_true", help="skip the per-algorithm peak-memory subprocesses")
    args = parser.parse_args(argv)

    set_torch_threads(1)
    config = AeBSConfig(n_aebs=args.n_aebs, n_ues=args.n_ues)
    algos = list(args.algos)
    notes = []

    models: dict[str, tuple[BaseAlgorithm, int]] = {}
    for algo in algos:
        model, per_step = build(algo, config, args)
        # warm-up plus a few training steps, so that every measured step trains (and lazy allocations are done)
        model.learn((args.warmup + 50) * per_step)
        models[algo] = (model, per_step)

    rates: dict[str, list[float]] = {algo: [] for algo in algos}
    for round_index in range(args.rounds):
        order = algos[round_index % len(algos) :] + algos[: round_index % len(algos)]
        for algo in order:
            model, per_step = models[algo]
            start = time.perf_counter()
            model.learn(args.steps * per_step, reset_num_timesteps=False)
            rates[algo].append(args.steps / (time.perf_counter() - start))

    env_rate = env_only_rate(config, 2_000)
    floor_ms = network_floor_ms(config, args.batch_size)
    ddpg_rate = statistics.median(rates["ddpg"]) if "ddpg" in rates else float("nan")
    results: dict[str, dict[str, float]] = {}
    for algo in algos:
        median = statistics.median(rates[algo])
        results[algo] = dict(
            rate=median,
            rate_min=min(rates[algo]),
            rate_max=max(rates[algo]),
            ratio=median / ddpg_rate,
            params=float(n_params(models[algo][0])),
        )
    if not args.no_memory:
        del models
        for algo in algos:
            peak, growth, torch_mib, buffer_mib = memory_mib(algo, config, args)
            results[algo].update(peak_mib=peak, growth_mib=growth, torch_mib=torch_mib, buffer_mib=buffer_mib)

    print(
        f"\nM = {args.n_aebs} AeBSs, {args.n_ues} UEs; net [64, 64], batch {args.batch_size}, train_freq 1, "
        f"gradient_steps 1, torch threads {th.get_num_threads()}; {args.rounds} rounds x {args.steps} steps "
        f"after {args.warmup} warm-up steps; {platform.processor() or platform.machine()}, torch {th.__version__}\n"
    )
    header = "| algorithm | env-steps/s (median) | min-max | vs DDPG | parameters |"
    rule = "|---|---:|---:|---:|---:|"
    if not args.no_memory:
        header += " peak RSS MiB | RSS growth MiB | torch state MiB | replay buffer MiB (allocated) |"
        rule += "---:|---:|---:|---:|"
    print(header)
    print(rule)
    for algo in algos:
        r = results[algo]
        row = (
            f"| {NAMES[algo]} | {r['rate']:.0f} | {r['rate_min']:.0f}-{r['rate_max']:.0f} | {r['ratio']:.2f}x "
            f"| {int(r['params']):,} |"
        )
        if not args.no_memory:
            row += f" {r['peak_mib']:.0f} | {r['growth_mib']:+.1f} | {r['torch_mib']:.2f} | {r['buffer_mib']:.0f} |"
        print(row)
    print(f"| env only (random actions) | {env_rate:.0f} | | | |" + (" | | | |" if not args.no_memory else ""))
    print(
        f"\nLower bound of one HCMIX/QMIX/VDN-DDPG train step, the dense products and ReLUs of its per-agent networks "
        f"alone (no mixer, optimizer or autograd; `network_floor_ms`): {floor_ms:.2f} ms"
    )
    if "ddpg" in rates:
        print(f"Stock DDPG's whole env step (collection + train): {1e3 / ddpg_rate:.2f} ms")
    for note in notes:
        print(f"\n{note}")
    results["floor"] = dict(train_step_ms=floor_ms)
    return results


if __name__ == "__main__":
    main()
