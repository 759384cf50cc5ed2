"""Where one HCMIX/QMIX/VDN-DDPG gradient step spends its time, phase by phase (CPU ms, median over steps).

The phases replay :meth:`sb3_hcmix.HCMIXDDPG.train` with a timer between them (same calls, same order), on a
model that has collected ``--warmup`` random steps: replay sampling, the target (target actor, target per-agent
critics, target mixer), the critic step (per-agent critics, mixer, backward, Adam), the actor step (actors, critics
again, the frozen mixer, backward, Adam) and the Polyak update.

Usage::

    python benchmarks/profile_train_step.py                 # hgcn, qmix and vdn; M = 10, 100 UEs, batch 256
    python benchmarks/profile_train_step.py --mixers hgcn --steps 500
    python benchmarks/profile_train_step.py --mixers hgcn --compile-mixer     # torch.compile of the mixers
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th
from torch.nn import functional as F

from env import AeBSConfig, MultiAeBSJointEnv
from sb3_hcmix import HCMIXDDPG
from sb3_hcmix.hcmix.hcmix import _polyak_update_foreach
from sb3_hcmix.utils import set_torch_threads

PHASES = (
    "sample", "target actor", "target critics", "target mixer", "critics", "mixer", "critic backward", "critic Adam",
    "actors", "critics (actor loss)", "frozen mixer", "actor backward", "actor Adam", "polyak",
)


def profile(mixer: str, config: AeBSConfig, batch_size: int, warmup: int, steps: int,
            compile_mixer: bool = False) -> dict[str, float]:
    """Median CPU ms of each phase of one gradient step (and their sum, ``total``).

    ``compile_mixer`` wraps the online and target mixers' ``forward`` and ``frozen_forward`` in ``torch.compile``
    (inductor, static shapes) first; the compile time is reported as ``compile_s``.
    """
    model = HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(config), mixer=mixer, batch_size=batch_size,
                      learning_starts=warmup, seed=0, device="cpu",
                      policy_kwargs=dict(net_arch=[64, 64]))
    model.learn(warmup + 10)
    compile_s = 0.0
    if compile_mixer:
        start = time.perf_counter()
        for module in (model.critic.mixer, model.critic_target.mixer):
            module.forward = th.compile(module.forward, dynamic=False)
            module.frozen_forward = th.compile(module.frozen_forward, dynamic=False)
        model.train(2, batch_size)  # compiles every graph the step uses
        compile_s = time.perf_counter() - start
    times: dict[str, list[float]] = {name: [] for name in PHASES}
    critic, critic_target = model.critic, model.critic_target
    marks: list[float] = []
    mark = marks.append
    for step in range(steps + 20):
        marks.clear()
        mark(time.perf_counter())
        data = model.replay_buffer.sample(batch_size)
        mark(time.perf_counter())
        with th.no_grad():
            next_actions = model.actor_target(data.next_observations)
            mark(time.perf_counter())
            next_obs, next_state = critic_target.split(data.next_observations)
            next_qs = critic_target.agent_q_values(next_obs, next_actions)
            mark(time.perf_counter())
            next_q = critic_target.mixer(next_qs, next_state, next_obs)
            mark(time.perf_counter())
            target_q = data.rewards + (1 - data.dones) * model.gamma * next_q
        agent_obs, state = critic.split(data.observations)
        agent_qs = critic.agent_q_values(agent_obs, data.actions)
        mark(time.perf_counter())
        critic_loss = F.mse_loss(critic.mixer(agent_qs, state, agent_obs), target_q)
        mark(time.perf_counter())
        critic.optimizer.zero_grad()
        critic_loss.backward()
        mark(time.perf_counter())
        critic.optimizer.step()
        mark(time.perf_counter())
        pre_tanh = model.actor.forward_preactivation(data.observations)
        actions = th.tanh(pre_tanh).flatten(1)
        mark(time.perf_counter())
        agent_qs = critic.agent_q_values(agent_obs, actions)
        mark(time.perf_counter())
        q_tot = critic.mixer.frozen_forward(agent_qs, state, agent_obs)
        mark(time.perf_counter())
        actor_loss = -q_tot.mean() + model.actor_reg_coef * pre_tanh.pow(2).mean()
        model.actor.optimizer.zero_grad()
        actor_loss.backward(inputs=model._actor_params)
        mark(time.perf_counter())
        model.actor.optimizer.step()
        mark(time.perf_counter())
        _polyak_update_foreach(model._polyak_params, model._polyak_target_params, model.tau)
        mark(time.perf_counter())
        if step >= 20:
            for name, start, end in zip(PHASES, marks[:-1], marks[1:]):
                times[name].append(end - start)
    result = {name: 1e3 * statistics.median(values) for name, values in times.items()}
    result["total"] = sum(result.values())
    result["compile_s"] = compile_s
    return result


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mixers", nargs="+", default=["hgcn", "qmix", "vdn"], choices=["hgcn", "qmix", "vdn"])
    parser.add_argument("--steps", type=int, default=300, help="profiled gradient steps per mixer")
    parser.add_argument("--warmup", type=int, default=300, help="random steps collected first")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--n-aebs", type=int, default=10)
    parser.add_argument("--n-ues", type=int, default=100)
    parser.add_argument("--compile-mixer", action="store_true", help="torch.compile the mixers first")
    args = parser.parse_args(argv)
    set_torch_threads(1)
    config = AeBSConfig(n_aebs=args.n_aebs, n_ues=args.n_ues)
    results = {m: profile(m, config, args.batch_size, args.warmup, args.steps, args.compile_mixer)
               for m in args.mixers}
    compiled = ""
    if args.compile_mixer:
        compiled = ", mixers compiled (" + ", ".join(f"{results[m]['compile_s']:.0f} s" for m in args.mixers) + ")"
    print(f"\nCPU ms per gradient step (median of {args.steps}), M = {args.n_aebs}, batch {args.batch_size}, "
          f"1 thread{compiled}\n")
    print("| phase | " + " | ".join(args.mixers) + " |")
    print("|---|" + "---:|" * len(args.mixers))
    for name in (*PHASES, "total"):
        print(f"| {name} | " + " | ".join(f"{results[m][name]:.2f}" for m in args.mixers) + " |")
    return results


if __name__ == "__main__":
    main()
