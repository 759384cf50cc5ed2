"""The plugin's learners on PettingZoo tasks nobody here wrote (mpe2), with the diagnostics that say why they fail.

    python benchmarks/external.py --task simple_spread --algo vdn --seeds 0 1 2 3 4 --steps 120000 --out ext/vdn.jsonl
    python benchmarks/external.py --task simple_spread --algo vdn --set policy_kwargs.n_critics=2 target_policy_noise=0.2 --out ext/vdn-td3.jsonl
    python benchmarks/external.py --task simple_reference --algo ippo --out ext/ippo.jsonl
    python benchmarks/external.py --task simple_spread --algo random zero scripted --out ext/refs.jsonl
    python benchmarks/external.py --summarize ext/*.jsonl            # the tables of docs/BENCHMARKS.md

The tasks are the issue's setups: ``simple_spread_v4`` (N = 3, local_ratio 0.5) and ``simple_reference_v3`` (2 agents
that talk), continuous actions, 25 cycles, through :class:`sb3_hcmix.wrappers.ParallelJointEnv` with the mean
reward. The score is the **per-agent mean return**: the episode's sum of the agents' mean reward, on ``--n-eval``
deterministic episodes reset with fixed seeds (disjoint from training), the same for every algorithm and reference.

Every ``--eval-every`` env steps a learner's run records, besides that score: Q_tot of the evaluation episodes' first
states under the policy's own action against the discounted return the policy then collects in the episode (the
over-estimation; the episode is truncated, so the realised value also adds the critic's own bootstrap at the end),
the mixer's slopes and the actors' saturation on one replay minibatch (``learning_diagnostics.critic_diagnostics``),
and where the agents are: the mean distance from each landmark to its nearest agent at the episode's end, and the
mean distance of the agents from the arena's centre (mpe2 has no walls: a saturated actor flies them away).

References (``--algo random zero scripted``): uniform random actions, the zero action (0 in [-1, 1], no force), and a
scripted policy with the world's state: simple_spread sends the agents to the landmarks by a minimum-distance
assignment; simple_reference sends each agent to its own goal landmark (an oracle: the real task must learn it from
the other agent's message). ``--algo ippo`` is SB3 PPO with SuperSuit parameter sharing (one policy, one slot per
agent, :class:`sb3_hcmix.vec_env.SuperSuitVecEnv`). Runs go to a pool of ``--workers`` processes (one torch thread).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from scipy.optimize import linear_sum_assignment
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learning_diagnostics import critic_diagnostics, parse_assignments  # noqa: E402

from env.evaluation import mean_confidence_interval  # noqa: E402
from sb3_hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG  # noqa: E402
from sb3_hcmix.utils import set_torch_threads  # noqa: E402
from sb3_hcmix.wrappers import ParallelJointEnv  # noqa: E402

EVAL_SEED = 100_000  #: first reset seed of the evaluation episodes
LEARNERS = {"hcmix": HCMIXDDPG, "qmix": QMIXDDPG, "vdn": VDNDDPG}
REFERENCES = ("random", "zero", "scripted")
TASKS = ("simple_spread", "simple_reference")


def make_parallel_env(task: str) -> Any:
    if task == "simple_spread":
        from mpe2 import simple_spread_v4

        return simple_spread_v4.parallel_env(N=3, local_ratio=0.5, max_cycles=25, continuous_actions=True)
    if task == "simple_reference":
        from mpe2 import simple_reference_v3

        return simple_reference_v3.parallel_env(local_ratio=0.5, max_cycles=25, continuous_actions=True)
    raise ValueError(f"task must be one of {TASKS}, got {task!r}")


def make_joint_env(task: str) -> ParallelJointEnv:
    return ParallelJointEnv(make_parallel_env(task), reward="mean")


def _world(env: ParallelJointEnv) -> Any:
    return env.parallel_env.unwrapped.world


def scripted_action(env: ParallelJointEnv, task: str) -> np.ndarray:
    """The joint action in [-1, 1] that pushes each agent towards its scripted landmark, proportionally to the
    offset (mpe2's continuous action is [no-op, -x force, +x force, -y force, +y force] in [0, 1]; the rest, the
    message of simple_reference, stays at its centre)."""
    world = _world(env)
    agents, landmarks = world.agents, world.landmarks
    pos = np.array([a.state.p_pos for a in agents])
    if task == "simple_spread":
        marks = np.array([lm.state.p_pos for lm in landmarks])
        rows, cols = linear_sum_assignment(np.linalg.norm(pos[:, None] - marks[None], axis=-1))
        target = marks[cols[np.argsort(rows)]]
    else:
        target = np.array([a.goal_b.state.p_pos for a in agents])
    # velocity damping 0.25 per step and a force gain: a proportional push with a damped approach
    push = np.clip(3.0 * (target - pos) - 1.0 * np.array([a.state.p_vel for a in agents]), -1.0, 1.0)
    dim = env.joint_layout.agent_action_dim
    act = np.zeros((len(agents), dim))
    act[:, 2], act[:, 1] = np.maximum(push[:, 0], 0), np.maximum(-push[:, 0], 0)
    act[:, 4], act[:, 3] = np.maximum(push[:, 1], 0), np.maximum(-push[:, 1], 0)
    # [0, 1] -> [-1, 1]; a message (simple_reference, dims 5..) stays at 0.5 -> 0
    joint = act * 2.0 - 1.0
    joint[:, 5:] = 0.0
    joint[:, 0] = -1.0
    return joint.reshape(-1).astype(np.float32)


def evaluate(policy: Any, task: str, n_episodes: int, gamma: float = 0.99, q_fn: Any = None) -> dict[str, float]:
    """Per-agent mean return of ``policy(obs, env)`` on the fixed evaluation episodes, where the agents end, and with
    ``q_fn`` (the learner's Q_tot of a joint observation under its own action) the over-estimation at t = 0."""
    env = make_joint_env(task)
    returns, disc, q0, cover, spread, saturated = [], [], [], [], [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=EVAL_SEED + episode)
        if q_fn is not None:
            q0.append(q_fn(obs))
        total = discounted = 0.0
        t, done = 0, False
        while not done:
            action = np.asarray(policy(obs, env), dtype=np.float32)
            saturated.append(float((np.abs(action) > 0.95).mean()))
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            discounted += gamma**t * reward
            t += 1
            done = terminated or truncated
        if q_fn is not None:
            discounted += gamma**t * q_fn(obs)  # truncated: the rest of the value is the critic's own bootstrap
        world = _world(env)
        pos = np.array([a.state.p_pos for a in world.agents])
        marks = np.array([lm.state.p_pos for lm in world.landmarks])
        cover.append(float(np.linalg.norm(marks[:, None] - pos[None], axis=-1).min(axis=1).mean()))
        spread.append(float(np.linalg.norm(pos, axis=-1).mean()))
        returns.append(total)
        disc.append(discounted)
    out = {"return": float(np.mean(returns)), "return_std": float(np.std(returns)),
           "landmark_to_agent_m": float(np.mean(cover)), "agent_from_centre_m": float(np.mean(spread)),
           "eval_saturated_frac": float(np.mean(saturated))}
    if q_fn is not None:
        out.update(q0_mean=float(np.mean(q0)), realised_discounted_return=float(np.mean(disc)))
    return out


def reference_policy(name: str, task: str, seed: int) -> Any:
    rng = np.random.default_rng(seed)
    if name == "random":
        return lambda obs, env: rng.uniform(-1.0, 1.0, env.action_space.shape)
    if name == "zero":
        return lambda obs, env: np.zeros(env.action_space.shape)
    return lambda obs, env: scripted_action(env, task)


def build_learner(algo: str, task: str, seed: int, n_envs: int, hyper: dict[str, Any]) -> Any:
    nested = {k.split(".", 1)[1]: hyper.pop(k) for k in list(hyper) if k.startswith("policy_kwargs.")}
    if nested:
        hyper["policy_kwargs"] = {**hyper.get("policy_kwargs", {}), **nested}
    if algo == "ippo":
        from stable_baselines3 import PPO

        from sb3_hcmix.vec_env import SuperSuitVecEnv

        env = SuperSuitVecEnv(make_parallel_env(task), n_copies=n_envs)
        return PPO("MlpPolicy", env, seed=seed, device="cpu", **hyper)
    env = make_joint_env(task) if n_envs == 1 else DummyVecEnv([lambda: make_joint_env(task)] * n_envs)
    return LEARNERS[algo]("MlpPolicy", env, seed=seed, device="cpu", **hyper)


def learner_policy(model: Any, algo: str) -> Any:
    if algo != "ippo":
        return lambda obs, env: model.predict(obs, deterministic=True)[0]

    def act(obs: np.ndarray, env: ParallelJointEnv) -> np.ndarray:
        layout = env.joint_layout
        agent_obs = obs[: layout.n_agents * layout.agent_obs_dim].reshape(layout.n_agents, -1)
        action, _ = model.predict(agent_obs, deterministic=True)  # in the agents' own [0, 1] bounds
        return (np.clip(action, 0.0, 1.0) * 2.0 - 1.0).reshape(-1)

    return act


def q_of(model: Any) -> Any:
    if not isinstance(model, HCMIXDDPG):
        return None

    def q(obs: np.ndarray) -> float:
        with th.no_grad():
            x = th.as_tensor(obs[None], dtype=th.float32)
            return float(model.critic.q_tot(x, model.actor(x)))

    return q


def _append(path: str, row: dict) -> None:
    # one short line per append (O_APPEND): the pool's workers write their checkpoints as they come
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


class _Checkpoints(BaseCallback):
    def __init__(self, every: int, job: dict, rows: list[dict], slots: int) -> None:
        super().__init__()
        self.every, self.job, self.rows, self.slots = every * slots, job, rows, slots
        self.next_at = self.every
        self.t0, self.cpu0, self.spent_cpu = time.perf_counter(), time.process_time(), 0.0

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_at:
            self.next_at += self.every * (1 + (self.num_timesteps - self.next_at) // self.every)
            c0 = time.process_time()
            self.rows.append(checkpoint(self.model, self.job, self.num_timesteps // self.slots,
                                        c0 - self.cpu0 - self.spent_cpu))
            _append(self.job["out"], self.rows[-1])
            self.spent_cpu += time.process_time() - c0
        return True


def checkpoint(model: Any, job: dict, step: int, train_cpu_s: float) -> dict:
    row = {"label": job["label"], "task": job["task"], "algo": job["algo"], "seed": job["seed"], "set": job["set"],
           "n_envs": job["n_envs"], "step": int(step), "train_cpu_s": float(train_cpu_s)}
    row.update(evaluate(learner_policy(model, job["algo"]), job["task"], job["n_eval"],
                        gamma=float(getattr(model, "gamma", 0.99)), q_fn=q_of(model)))
    if isinstance(model, HCMIXDDPG) and model.replay_buffer.size() > 0:
        row.update(critic_diagnostics(model))
    return row


def run_one(job: dict) -> list[dict]:
    set_torch_threads(1)
    if job["algo"] in REFERENCES:
        row = {"label": job["label"], "task": job["task"], "algo": job["algo"], "seed": job["seed"], "set": {},
               "n_envs": 1, "step": 0, "train_cpu_s": 0.0}
        row.update(evaluate(reference_policy(job["algo"], job["task"], job["seed"]), job["task"], job["n_eval"]))
        _append(job["out"], row)
        return [row]
    model = build_learner(job["algo"], job["task"], job["seed"], job["n_envs"], dict(job["set"]))
    slots = model.get_env().num_envs // job["n_envs"] if job["algo"] == "ippo" else 1
    rows: list[dict] = []
    model.learn(job["steps"] * slots, callback=_Checkpoints(job["eval_every"], job, rows, slots))
    return rows


def _ci(values: list[float], fmt: str = "{:.1f}") -> str:
    s = mean_confidence_interval(values)
    return f"{fmt.format(s.mean)} ± {fmt.format(s.half_width)}" if len(values) > 1 else fmt.format(s.mean)


def read_rows(paths: list[Path]) -> list[dict]:
    """The checkpoints of ``paths``; a run repeated with the same label and seed (the runs are deterministic on one
    CPU thread) counts once: the last row of each (task, label, seed, step) is kept."""
    rows = [json.loads(line) for p in paths for line in p.read_text().splitlines() if line.strip()]
    return list({(r["task"], r["label"], r["seed"], r["step"]): r for r in rows}.values())


def summarize(paths: list[Path]) -> None:
    rows = read_rows(paths)
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["label"]), []).append(r)
    print("| task | run | seeds | steps | training CPU s | last return | best checkpoint | worst after 20k | "
          "last within 10% of best | landmark→agent | agent from centre | saturated | Q_tot(s0) | realised |")
    print("|" + "---|" * 14)
    for (task, label), group in groups.items():
        final = max(r["step"] for r in group)
        # a run still going (or stopped early) is left out: every seed of a row is read at the same last step
        seeds = sorted({r["seed"] for r in group if r["step"] == final})
        per = {s: sorted((r for r in group if r["seed"] == s), key=lambda r: r["step"]) for s in seeds}
        last = [per[s][-1] for s in seeds]
        best = [max(r["return"] for r in per[s]) for s in seeds]
        late = [min((r["return"] for r in per[s] if r["step"] >= 20_000), default=np.nan) for s in seeds]
        # "within 10% of best": returns are negative, so 10% of the best's magnitude
        within = sum(per[s][-1]["return"] >= b - 0.1 * abs(b) for s, b in zip(seeds, best))

        def cell(key: str, fmt: str = "{:.2f}", last: list[dict] = last) -> str:
            values = [r[key] for r in last if key in r]
            return _ci(values, fmt) if values else "-"

        print(f"| {task} | {label} | {len(seeds)} | {last[0]['step']} | {cell('train_cpu_s', '{:.0f}')} | "
              f"{cell('return')} | {_ci(best)} | {_ci(late) if not np.isnan(late).all() else '-'} | "
              f"{within}/{len(seeds)} | {cell('landmark_to_agent_m')} | {cell('agent_from_centre_m')} | "
              f"{cell('eval_saturated_frac')} | {cell('q0_mean')} | {cell('realised_discounted_return')} |")


def curve(paths: list[Path]) -> None:
    rows = read_rows(paths)
    print("| task | run | step | seeds | return | saturated | Q_tot(s0) | realised | slope max |")
    print("|" + "---|" * 9)
    for key in dict.fromkeys((r["task"], r["label"]) for r in rows):
        group = [r for r in rows if (r["task"], r["label"]) == key]
        for step in sorted({r["step"] for r in group}):
            at = [r for r in group if r["step"] == step]
            q = [r["q0_mean"] for r in at if "q0_mean" in r]
            real = [r["realised_discounted_return"] for r in at if "realised_discounted_return" in r]
            slope = [r["slope_max"] for r in at if "slope_max" in r]
            print(f"| {key[0]} | {key[1]} | {step} | {len(at)} | {_ci([r['return'] for r in at])} | "
                  f"{np.mean([r['eval_saturated_frac'] for r in at]):.2f} | {_ci(q) if q else '-'} | "
                  f"{_ci(real) if real else '-'} | {np.max(slope) if slope else float('nan'):.3g} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", choices=TASKS, default="simple_spread")
    parser.add_argument("--algo", nargs="+", choices=(*LEARNERS, "ippo", *REFERENCES), default=["vdn"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=120_000, help="env steps per run (all copies)")
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--n-eval", type=int, default=50, help="evaluation episodes per checkpoint")
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="constructor keyword arguments (JSON values), e.g. gamma=0.95 policy_kwargs.n_critics=2")
    parser.add_argument("--label", default=None, help="the run's name in the tables (default: algo and --set)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="JSON lines file the checkpoints are appended to")
    parser.add_argument("--summarize", type=Path, nargs="+", default=None, metavar="JSONL")
    parser.add_argument("--curve", action="store_true", help="with --summarize: the per-checkpoint table too")
    args = parser.parse_args()
    if args.summarize:
        missing = [str(p) for p in args.summarize if not p.is_file()]
        if missing:
            parser.error(f"--summarize: no such file: {', '.join(missing)}")
        summarize(args.summarize)
        if args.curve:
            curve(args.summarize)
        return
    if args.out is None:
        parser.error("--out is required to run (or --summarize FILES)")
    for name, value in (("--steps", args.steps), ("--eval-every", args.eval_every), ("--n-eval", args.n_eval),
                        ("--n-envs", args.n_envs), ("--workers", args.workers)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    hyper = parse_assignments(args.set)
    jobs = []
    for algo in args.algo:
        label = args.label or " ".join([algo, *args.set]) + (f" n_envs={args.n_envs}" if args.n_envs > 1 else "")
        for seed in args.seeds:
            jobs.append(dict(label=label if algo not in REFERENCES else algo, task=args.task, algo=algo, seed=seed,
                             set=hyper if algo not in REFERENCES else {}, steps=args.steps,
                             eval_every=args.eval_every, n_eval=args.n_eval, n_envs=args.n_envs,
                             out=str(args.out)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(args.workers, len(jobs)), maxtasksperchild=1) as pool:
        for rows in pool.imap_unordered(run_one, jobs):
            last = rows[-1]
            print(f"{last['label']} seed {last['seed']}: step {last['step']} return {last['return']:.2f}", flush=True)
    summarize([args.out])


if __name__ == "__main__":
    main()
