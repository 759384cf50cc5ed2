"""Why a value-decomposition learner does or does not learn: deployment quality and the critic's internals over training.

    python benchmarks/learning_diagnostics.py --algo hcmix --seeds 0 1 2 3 4 --timesteps 20000 --out diag/hcmix.jsonl
    python benchmarks/learning_diagnostics.py --algo qmix --set gamma=0.95 --env-set obs_mode=paper --out diag/q.jsonl
    python benchmarks/learning_diagnostics.py --algo iddpg --n-envs 4 --set gradient_steps=10 --out diag/iddpg.jsonl
    python benchmarks/learning_diagnostics.py --summarize diag/*.jsonl
    python benchmarks/learning_diagnostics.py --summarize diag/long.jsonl --curve --optimized-ee 8.88 --plot curves.png

Every ``--eval-every`` steps each run records, on one replay minibatch: the scale of Q_tot and of its TD target, the
per-agent values Q_i, the mixer's slopes dQ_tot/dQ_i (what scales each actor's gradient) and the fraction of agents
whose slope is ~0, the critic's and actor's gradient norms, the policy's mean |a| and saturated fraction; and the
deployment EE of the deterministic policy on fixed evaluation episodes with its normalized score
(EE - random) / (k-means - random). One JSON line per (run, checkpoint); ``--summarize`` prints the table of
docs/ALGORITHMS.md (mean and 95% t-interval over seeds at the last checkpoint, and the best checkpoint).

For ``--algo iddpg`` (stock SB3 DDPG on one slot per agent, built as ``compare`` builds it) the same checkpoints hold
its shared critic's Q, TD loss and gradient norms (no mixer columns), and ``--set max_grad_norm=X`` probes gradient
clipping, which SB3's DDPG does not have. Every run also records, on the evaluation episodes, the colliding pairs per
step, the team return and the share of AeBSs ending at the area's edge.

``--set`` takes HCMIXDDPG keyword arguments (``policy_kwargs.<key>=...`` for the policy's; ``learning_rate=lin_<rate>``
for a rate decaying linearly to 0, as in a preset), ``--env-set`` AeBSConfig fields; values are parsed as JSON where
they can be. Runs go to a process pool of ``--workers`` (one torch thread each).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from env import AeBSConfig, MultiAeBSJointEnv
from env.evaluation import (
    evaluate_deployment_policy,
    iqm_bootstrap_interval,
    mean_confidence_interval,
    reference_scores,
    score_deployment,
)
from env.vec_env import make_aebs_vec_env
from experiments.algorithms import MIXER_OF, build_model, resolve_preset, to_sb3_units
from sb3_hcmix import HCMIXDDPG
from sb3_hcmix.presets import merge_hyperparams
from sb3_hcmix.utils import set_torch_threads

EVAL_SEED = 10_000  #: first reset seed of the evaluation episodes (disjoint from training resets)


def parse_assignments(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"error: expected key=value, got {item!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key] = value
    return out


def ddpg_critic_diagnostics(model: Any, batch_size: int = 256) -> dict[str, float]:
    """IDDPG (stock SB3 DDPG on one slot per agent): the shared critic's Q on one replay minibatch of single-agent
    transitions, its TD target and loss, the (unclipped: SB3's DDPG does not clip) gradient norms and the actions."""
    data = model.replay_buffer.sample(batch_size)
    critic, actor = model.critic, model.actor
    with th.no_grad():
        next_q = model.critic_target(data.next_observations, model.actor_target(data.next_observations))[0]
        target = data.rewards + (1 - data.dones) * model.gamma * next_q
    critic.optimizer.zero_grad()
    q = critic(data.observations, data.actions)[0]
    loss = th.nn.functional.mse_loss(q, target)
    loss.backward()
    critic_grad = th.sqrt(sum((p.grad.detach() ** 2).sum() for p in critic.parameters() if p.grad is not None))
    critic.optimizer.zero_grad()
    actor.optimizer.zero_grad()
    policy_actions = actor(data.observations)
    (-critic.q1_forward(data.observations, policy_actions).mean()).backward(inputs=list(actor.parameters()))
    actor_grad = th.sqrt(sum((p.grad.detach() ** 2).sum() for p in actor.parameters() if p.grad is not None))
    actor.optimizer.zero_grad()
    a = policy_actions.detach().abs()
    return {"q_tot_mean": float(q.detach().mean()), "agent_q_mean": float(q.detach().mean()),
            "target_mean": float(target.mean()), "td_loss": float(loss.detach()),
            "critic_grad_norm": float(critic_grad), "actor_grad_norm": float(actor_grad),
            "action_abs_mean": float(a.mean()), "action_saturated_frac": float((a > 0.95).float().mean())}


def critic_diagnostics(model: HCMIXDDPG, batch_size: int = 256) -> dict[str, float]:
    """Q scale, mixer slopes, gradient norms and action statistics on one replay minibatch (no parameter update)."""
    if not isinstance(model, HCMIXDDPG):
        return ddpg_critic_diagnostics(model, batch_size)
    data = model.replay_buffer.sample(batch_size)
    critic, actor = model.critic, model.actor
    with th.no_grad():
        next_q = model.critic_target.q_tot(data.next_observations, model.actor_target(data.next_observations))
        target = data.rewards + (1 - data.dones) * model.gamma * next_q
    agent_obs, state = critic.split(data.observations)
    agent_qs = critic.agent_q_values(agent_obs, data.actions).detach().requires_grad_(True)
    q_tot = critic.mixer(agent_qs, state, agent_obs)
    (slopes,) = th.autograd.grad(q_tot.sum(), agent_qs)
    extra: dict[str, float] = {}
    if hasattr(critic.mixer, "propagation_matrix"):
        # HGCN: is a dead slope the hypergraph's (agent j reaches no Q'_i: column of M ~ 0) or the QMIX part's?
        with th.no_grad():
            col = critic.mixer.propagation_matrix(agent_obs).sum(dim=1)  # (B, n): sum_i M_ij
        refined = critic.mixer.refine(agent_qs.detach(), agent_obs).detach().requires_grad_(True)
        (qmix_slopes,) = th.autograd.grad(critic.mixer.qmix(refined, state).sum(), refined)
        extra = {"hgcn_dead_column_frac": float((col.abs() < 1e-4).float().mean()),
                 "hgcn_column_sum_mean": float(col.mean()),
                 "qmix_dead_slope_frac": float((qmix_slopes.abs() < 1e-4).float().mean())}
    critic.optimizer.zero_grad()
    loss = th.nn.functional.mse_loss(critic.q_tot(data.observations, data.actions), target)
    loss.backward()
    critic_grad = th.sqrt(sum((p.grad.detach() ** 2).sum() for p in critic.parameters() if p.grad is not None))
    critic.optimizer.zero_grad()
    actor.optimizer.zero_grad()
    pre_tanh = actor.forward_preactivation(data.observations)
    policy_actions = th.tanh(pre_tanh)
    (-critic.q_tot(data.observations, policy_actions.flatten(1)).mean()).backward(inputs=list(actor.parameters()))
    actor_grad = th.sqrt(sum((p.grad.detach() ** 2).sum() for p in actor.parameters() if p.grad is not None))
    actor.optimizer.zero_grad()
    a = policy_actions.detach().abs()
    return {
        "q_tot_mean": float(q_tot.detach().mean()),
        "target_mean": float(target.mean()),
        "td_loss": float(loss.detach()),
        "agent_q_mean": float(agent_qs.detach().mean()),
        "agent_q_std": float(agent_qs.detach().std()),
        "slope_mean": float(slopes.mean()),
        "slope_min": float(slopes.min()),
        "slope_max": float(slopes.max()),
        "dead_slope_frac": float((slopes.abs() < 1e-4).float().mean()),
        "critic_grad_norm": float(critic_grad),
        "actor_grad_norm": float(actor_grad),
        "action_abs_mean": float(a.mean()),
        "action_saturated_frac": float((a > 0.95).float().mean()),
        **extra,
    }


class _Diagnostics(BaseCallback):
    """``every`` counts environment steps (all copies); SB3's counters run in ``slots`` per env step (IDDPG: M)."""

    def __init__(self, every: int, config: AeBSConfig, refs: Any, n_eval: int, record: dict, sink: list,
                 slots: int = 1) -> None:
        super().__init__()
        self.config, self.refs, self.n_eval, self.record, self.sink = config, refs, n_eval, record, sink
        self.every, self.slots = every * slots, slots
        self.next_at = self.every
        self.t0, self.cpu0 = time.perf_counter(), time.process_time()
        self.checkpoint_wall_s = self.checkpoint_cpu_s = 0.0  # spent in earlier checkpoints: not training

    def _on_step(self) -> bool:
        # with n copies num_timesteps grows by n per call: checkpoint at the first call at or past each multiple
        if self.num_timesteps >= self.next_at:
            self.next_at += self.every * (1 + (self.num_timesteps - self.next_at) // self.every)
            if self.num_timesteps > self.model.learning_starts:
                w0, c0 = time.perf_counter(), time.process_time()
                timing = {"train_wall_s": w0 - self.t0 - self.checkpoint_wall_s,
                          "train_cpu_s": c0 - self.cpu0 - self.checkpoint_cpu_s}
                self.sink.append(checkpoint(self.model, self.config, self.refs, self.n_eval, {**self.record, **timing},
                                            self.t0, self.slots))
                self.checkpoint_wall_s += time.perf_counter() - w0
                self.checkpoint_cpu_s += time.process_time() - c0
        return True


def checkpoint(model: HCMIXDDPG, config: AeBSConfig, refs: Any, n_eval: int, record: dict, t0: float,
               slots: int = 1) -> dict:
    wall_s = time.perf_counter() - t0
    result = evaluate_deployment_policy(model, config, n_episodes=n_eval, seed=EVAL_SEED)
    ee = result.deployment_ee_mbit_per_j
    score = score_deployment(result, refs).normalized_score  # per episode, against that episode's references
    row = dict(record, step=int(model.num_timesteps) // slots, wall_s=wall_s, deployment_ee=float(ee.mean()),
               episode_ee=float(result.episode_ee_mbit_per_j.mean()), normalized_score=float(score.mean()),
               kmeans_ee=float(refs.kmeans_ee_mbit_per_j.mean()), random_ee=float(refs.random_ee_mbit_per_j.mean()),
               # what the evaluation episodes did: colliding pairs per step (each costs collision_penalty of
               # reward), the team return, and the share of AeBSs that end within 1 m of the area's edge
               collisions_per_step=float((result.collisions / result.episode_length).mean()),
               episode_return=float(result.episode_return.mean()),
               border_frac=edge_fraction(result.final_layouts, config))
    row.update(critic_diagnostics(model))
    return row


def edge_fraction(final_layouts: np.ndarray, config: AeBSConfig, margin_m: float = 1.0) -> float:
    """Share of the AeBSs whose final position is within ``margin_m`` of the area's edge (where saturated actors
    park them)."""
    xy = np.asarray(final_layouts)
    return float(np.any((xy < margin_m) | (xy > config.area_m - margin_m), axis=-1).mean())


def clip_gradients(model: Any, max_grad_norm: float) -> None:
    """Probe for IDDPG (``--set max_grad_norm=...``): SB3's DDPG has no gradient clipping, so clip the actor's and the
    critic's gradient norm in a pre-step hook of each optimizer, as HCMIXDDPG's ``max_grad_norm`` does in its train."""
    def hook_for(params: list[th.nn.Parameter]) -> Any:
        def clip(*_: Any) -> None:  # a pre-step hook returning anything but None would replace step()'s arguments
            th.nn.utils.clip_grad_norm_(params, max_grad_norm)
        return clip

    for net in (model.actor, model.critic):
        net.optimizer.register_step_pre_hook(hook_for(list(net.parameters())))


def run_one(job: dict) -> list[dict]:
    set_torch_threads(1)
    config = AeBSConfig(**job["env_set"])
    hyper = dict(job["set"])
    policy_kwargs = {k.split(".", 1)[1]: hyper.pop(k) for k in list(hyper) if k.startswith("policy_kwargs.")}
    n_envs = job.get("n_envs", 1)
    slots, timesteps = 1, job["timesteps"]
    if job["algo"] == "iddpg":  # build_model's default preset, counters in agent slots as in compare
        if policy_kwargs:
            hyper["policy_kwargs"] = policy_kwargs
        clip = hyper.pop("max_grad_norm", None)
        steps, hyper = to_sb3_units("iddpg", config, timesteps, merge_hyperparams(resolve_preset("iddpg"), hyper))
        slots, timesteps = config.n_aebs, steps
        model = build_model("iddpg", config, hyper, seed=job["seed"], n_envs=n_envs, device="cpu")
        if clip is not None:
            clip_gradients(model, float(clip))
    else:
        env = MultiAeBSJointEnv(config) if n_envs == 1 else make_aebs_vec_env(config, n_envs=n_envs, seed=job["seed"])
        model = HCMIXDDPG("MlpPolicy", env, mixer=MIXER_OF[job["algo"]], seed=job["seed"],
                          policy_kwargs=policy_kwargs, **hyper)
    refs = reference_scores(config, seed=EVAL_SEED, n_episodes=job["n_eval"], optimizer_starts=None)
    rows: list[dict] = []
    record = {"label": job["label"], "algo": job["algo"], "seed": job["seed"], "set": job["set"],
              "env_set": job["env_set"], "n_envs": n_envs}
    model.learn(timesteps, callback=_Diagnostics(job["every"], config, refs, job["n_eval"], record, rows, slots))
    return rows


def _ci(values: list[float], pattern: str = "{:.2f}") -> str:
    if not values:
        return "-"
    s = mean_confidence_interval(values)
    half = s.half_width
    return f"{pattern.format(s.mean)} ± {pattern.format(half)}"


def time_to_quality(group: list[dict], threshold: float) -> tuple[list[float], list[float], list[float], int]:
    """Env steps, wall seconds and training CPU seconds (checkpoints excluded; rows of earlier versions have none) at
    which each seed's normalized score first reached ``threshold``, and the number of seeds."""
    steps, walls, cpus, seeds = [], [], [], sorted({r["seed"] for r in group})
    for seed in seeds:
        hit = [r for r in sorted(group, key=lambda r: r["step"]) if r["seed"] == seed and
               r["normalized_score"] >= threshold]
        if hit:
            steps.append(float(hit[0]["step"]))
            walls.append(float(hit[0]["wall_s"]))
            if "train_cpu_s" in hit[0]:
                cpus.append(float(hit[0]["train_cpu_s"]))
    return steps, walls, cpus, len(seeds)


def _iqm(values: list[float]) -> str:
    s = iqm_bootstrap_interval(values)
    return f"{s.iqm:.2f} [{s.low:.2f}, {s.high:.2f}]"


def _read(paths: list[Path]) -> list[dict]:
    return [json.loads(line) for p in paths for line in p.read_text().splitlines() if line.strip()]


def summarize(paths: list[Path], thresholds: tuple[float, ...] = (0.5, 1.0), optimized_ee: float | None = None) -> None:
    """The last-checkpoint table; with ``optimized_ee`` (Mbit/J on the same evaluation episodes) a fraction column."""
    rows = _read(paths)
    by_label: dict[str, list[dict]] = {}
    for r in rows:
        by_label.setdefault(r["label"], []).append(r)
    print("| run | seeds | last step | normalized score | IQM [95% bootstrap] | deployment EE (Mbit/J) | "
          + ("fraction of optimized | " if optimized_ee else "") + "best checkpoint score | "
          + " | ".join(f"steps to {t} (reached) | wall s to {t} | training CPU s to {t}" for t in thresholds) + " |")
    print("|" + "---|" * (7 + bool(optimized_ee) + 3 * len(thresholds)))
    for label, group in by_label.items():
        seeds = sorted({r["seed"] for r in group})
        last = [max((r for r in group if r["seed"] == s), key=lambda r: r["step"]) for s in seeds]
        best = [max(r["normalized_score"] for r in group if r["seed"] == s) for s in seeds]
        cells = []
        for t in thresholds:
            steps, walls, cpus, n = time_to_quality(group, t)
            cells += [f"{_ci(steps, '{:.0f}')} ({len(steps)}/{n})", _ci(walls, "{:.0f}"), _ci(cpus, "{:.0f}")]
        ee = [r["deployment_ee"] for r in last]
        fraction = f"{_ci([e / optimized_ee for e in ee])} | " if optimized_ee else ""
        print(f"| {label} | {len(seeds)} | {last[0]['step']} | {_ci([r['normalized_score'] for r in last])} | "
              f"{_iqm([r['normalized_score'] for r in last])} | {_ci(ee)} | {fraction}{_ci(best)} | "
              + " | ".join(cells) + " |")
    print()
    keys = ("q_tot_mean", "agent_q_mean", "slope_max", "dead_slope_frac", "hgcn_dead_column_frac", "critic_grad_norm",
            "td_loss", "action_abs_mean", "action_saturated_frac", "collisions_per_step", "border_frac")
    print("Critic internals at the last checkpoint (mean over seeds; the maximum over seeds in brackets):")
    print("| run | " + " | ".join(keys) + " |")
    print("|" + "---|" * (1 + len(keys)))
    for label, group in by_label.items():
        seeds = sorted({r["seed"] for r in group})
        last = [max((r for r in group if r["seed"] == s), key=lambda r: r["step"]) for s in seeds]
        cells = []
        for k in keys:
            values = [r[k] for r in last if k in r]
            cells.append(f"{np.mean(values):.3g} [{np.max(values):.3g}]" if values else "-")
        print(f"| {label} | " + " | ".join(cells) + " |")



def curve_table(paths: list[Path], optimized_ee: float | None = None) -> None:
    """Per checkpoint and run: normalized score (mean, 95% t-interval; IQM, bootstrap), deployment EE, wall time."""
    rows = _read(paths)
    print("| run | step | seeds | normalized score | IQM [95% bootstrap] | deployment EE (Mbit/J) | "
          + ("fraction of optimized | " if optimized_ee else "") + "wall s |")
    print("|" + "---|" * (7 + bool(optimized_ee)))
    for label in dict.fromkeys(r["label"] for r in rows):
        group = [r for r in rows if r["label"] == label]
        for step in sorted({r["step"] for r in group}):
            at = [r for r in group if r["step"] == step]
            scores, ee = [r["normalized_score"] for r in at], [r["deployment_ee"] for r in at]
            fraction = f"{_ci([e / optimized_ee for e in ee])} | " if optimized_ee else ""
            print(f"| {label} | {step} | {len(at)} | {_ci(scores)} | {_iqm(scores)} | {_ci(ee)} | {fraction}"
                  f"{_ci([r['wall_s'] for r in at], '{:.0f}')} |")


def plot_curves(paths: list[Path], out: Path, optimized_ee: float | None = None) -> None:
    """Normalized score (and, with ``optimized_ee``, the fraction of the optimized EE) against environment steps and
    against wall seconds: mean and 95% t-band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _read(paths)
    metrics = [("normalized score", lambda r: r["normalized_score"])]
    if optimized_ee:
        metrics.append(("fraction of the optimized EE", lambda r: r["deployment_ee"] / optimized_ee))
    fig, axes = plt.subplots(len(metrics), 2, figsize=(10, 3.8 * len(metrics)), squeeze=False)
    for label in dict.fromkeys(r["label"] for r in rows):
        group = [r for r in rows if r["label"] == label]
        steps = sorted({r["step"] for r in group})
        walls = [np.mean([r["wall_s"] for r in group if r["step"] == st]) for st in steps]
        for row, (_, value) in enumerate(metrics):
            stats = [mean_confidence_interval([value(r) for r in group if r["step"] == st]) for st in steps]
            mean = np.array([s.mean for s in stats])
            half = np.nan_to_num(np.array([s.half_width for s in stats]))
            n = max(s.n for s in stats)
            for ax, x in zip(axes[row], (steps, walls)):
                ax.plot(x, mean, marker="o", markersize=3, label=f"{label} (n={n})")
                ax.fill_between(x, mean - half, mean + half, alpha=0.15)
    for row, (ylabel, _) in enumerate(metrics):
        for ax, xlabel in zip(axes[row], ("environment steps", "wall seconds (mean over seeds)")):
            if row == 0:
                ax.axhline(0.0, color="black", linestyle=":", linewidth=1, label="random layout")
                ax.axhline(1.0, color="black", linestyle="--", linewidth=1, label="k-means layout")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=[*sorted(MIXER_OF), "iddpg"], default="hcmix",
                        help="a mixing learner (HCMIXDDPG with --set on its constructor defaults), or IDDPG (stock SB3 "
                             "DDPG, one slot per agent, with --set on build_model's default preset)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--eval-every", type=int, default=2_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="HCMIXDDPG keyword arguments")
    parser.add_argument("--env-set", nargs="*", default=["obs_mode=local"], metavar="KEY=VALUE",
                        help="AeBSConfig fields (default: obs_mode=local)")
    parser.add_argument("--label", default=None, help="name of this setting in the summary (default: from the options)")
    parser.add_argument("--n-envs", type=int, default=1,
                        help="environment copies in one batched AeBSVecEnv (env steps count all copies)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, help="JSON-lines file to append the checkpoints to")
    parser.add_argument("--summarize", type=Path, nargs="*", help="print the summary table of these files and exit")
    parser.add_argument("--plot", type=Path, help="with --summarize: also write the learning curves to this PNG")
    parser.add_argument("--curve", action="store_true", help="with --summarize: also print every checkpoint's row")
    parser.add_argument("--optimized-ee", type=float, default=None, metavar="MBIT_PER_J",
                        help="with --summarize: the optimized layout's mean EE on the same evaluation episodes, for a "
                             "fraction-of-optimized column (docs/RESULTS.md says how it was computed)")
    args = parser.parse_args()
    if args.optimized_ee is not None and not (math.isfinite(args.optimized_ee) and args.optimized_ee > 0):
        parser.error(f"--optimized-ee must be a positive number of Mbit/J, got {args.optimized_ee!r}")
    if args.summarize:
        missing = [str(path) for path in args.summarize if not path.is_file()]
        if missing:
            parser.error(f"--summarize: no such file: {', '.join(missing)}")
        summarize(args.summarize, optimized_ee=args.optimized_ee)
        if args.curve:
            print()
            curve_table(args.summarize, optimized_ee=args.optimized_ee)
        if args.plot:
            plot_curves(args.summarize, args.plot, optimized_ee=args.optimized_ee)
        return
    hyper, env_set = parse_assignments(args.set), parse_assignments(args.env_set)
    label = args.label or " ".join([args.algo, *args.set, *args.env_set])
    if args.n_envs < 1:
        parser.error(f"--n-envs must be a positive integer, got {args.n_envs}")
    if args.n_envs > 1:
        label = args.label or f"{label} n_envs={args.n_envs}"
    jobs = [dict(algo=args.algo, seed=s, timesteps=args.timesteps, every=args.eval_every, n_eval=args.eval_episodes,
                 set=hyper, env_set=env_set, label=label, n_envs=args.n_envs) for s in args.seeds]
    out = args.out
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for rows in pool.imap_unordered(run_one, jobs):
            last = rows[-1] if rows else {}
            print(f"{label} seed {last.get('seed')}: score {last.get('normalized_score', float('nan')):.2f} "
                  f"EE {last.get('deployment_ee', float('nan')):.2f} ({last.get('wall_s', 0):.0f} s)", flush=True)
            if out is not None:
                with out.open("a") as fh:
                    fh.writelines(json.dumps(r) + "\n" for r in rows)
    if out is not None:
        summarize([out])


if __name__ == "__main__":
    sys.exit(main())
