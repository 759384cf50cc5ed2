"""Can a trained critic choose among distant candidates? Its ranking of single relocations against the simulator's.

The relocations that close the gap to the optimum are single AeBSs moved a kilometre or more onto a group of UEs
(docs/ALGORITHMS.md, "How many role changes the gap needs"), and an actor following its critic's gradient does not
find them. An action choice that evaluates the critic at candidate actions and takes the best (a pointer over the
UEs) would, if the critic ranks those candidates as the simulator does. This script measures that ranking.

For each run directory (a learner with a Q critic, a mixing learner or the joint DDPG / TD3, trained with
``hint_residual_m`` = R and ``hint_snap_to_ue``, so that an action names a UE) and each evaluation episode: the policy flies its deterministic episode; at the last state, for
every AeBS i and every UE j within R per axis of i's hinted site, the candidate joint action is the policy's own
with agent i's action replaced by the one that names UE j. The critic's gain is Q_tot(s, candidate) − Q_tot(s,
policy); the true gain is the hover objective with AeBS i moved onto UE j, the others where they are, minus the
objective now (candidates closer than ``min_separation_m`` to another AeBS, which the env would revert, are left
out). The critic values a discounted return, and a relocation costs EE on the way, so the script also computes the
return gain: the discounted sum of the rewards (the objective in Mbit/J, flight power included) while AeBS i flies
to UE j as the env flies it (at most ``max_step_m`` per axis and step) and then hovers for ever, minus hovering
where it is, with the model's gamma. Per run, over the episodes: Spearman's rank correlation of the critic's gain
with the true gain and with the return gain, and of the two, the true gain of the critic's top choice and of its
top 10, against the mean candidate's and the best one's, and the share of improving candidates.

    python benchmarks/candidate_ranking.py results/snap1000-vdn/runs/*/vdn-*/seed* --episodes 10

(docs/ALGORITHMS.md, "Hypothesis: a pointer over the UEs", has the commands that train those runs.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th
from scipy.stats import spearmanr

from env import AeBSConfig, MultiAeBSJointEnv, qos
from env.evaluation.statistics import mean_confidence_interval
from env.physics import evaluate_deployment
from experiments.algorithms import load_model

_TOP = 10


def _objective_mbit_per_j(layouts: np.ndarray, ue: np.ndarray, tx: np.ndarray, config: AeBSConfig,
                          speed_mps: np.ndarray | None = None) -> np.ndarray:
    metrics = evaluate_deployment(layouts, ue, np.broadcast_to(tx, layouts.shape[:-1]), config, speed_mps)
    return qos.objective_value(metrics.energy_efficiency, metrics.rate_shortfall, config) * 1e-6


def return_gains(xy: np.ndarray, agent: np.ndarray, target_xy: np.ndarray, ue: np.ndarray, tx: np.ndarray,
                 config: AeBSConfig, gamma: float) -> np.ndarray:
    """Discounted return of flying AeBS ``agent[c]`` to ``target_xy[c]`` and hovering there, the others hovering,
    minus that of hovering where all are (rewards in Mbit/J; the env's per-axis move limit; C4 is not applied)."""
    n, rows = agent.size, np.arange(agent.size)
    pos = np.repeat(xy[None], n, axis=0)
    value, discount = np.zeros(n), 1.0
    steps = int(np.ceil(np.abs(target_xy - xy[agent]).max() / config.max_step_m)) if n else 0
    for _ in range(steps):
        move = np.clip(target_xy - pos[rows, agent], -config.max_step_m, config.max_step_m)
        pos[rows, agent] += move
        speed = np.zeros(pos.shape[:-1])
        speed[rows, agent] = np.linalg.norm(move, axis=-1) / config.dt_s
        value += discount * _objective_mbit_per_j(pos, ue, tx, config, speed)
        discount *= gamma
    value += discount * _objective_mbit_per_j(pos, ue, tx, config) / (1.0 - gamma)
    return value - _objective_mbit_per_j(xy, ue, tx, config) / (1.0 - gamma)


def candidate_gains(model, config: AeBSConfig, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(critic gain, true gain, return gain) of every feasible single relocation at the end of the episode of reset
    ``seed``."""
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=seed)
    for _ in range(config.max_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    sim = env.sim
    xy, ue, tx, sites = sim.aebs_xy.copy(), sim.ue_xy, sim.tx_power_w, sim.site_xy
    m = config.n_aebs
    policy_action, _ = model.predict(obs, deterministic=True)
    offsets = (ue[None, :, :] - sites[:, None, :]) / config.hint_residual_m  # (M, U, 2): the action naming UE j
    agent, target = np.nonzero(np.all(np.abs(offsets) <= 1.0, axis=-1))
    moved = np.repeat(xy[None], agent.size, axis=0)
    moved[np.arange(agent.size), agent] = ue[target]
    gap_m = np.linalg.norm(moved[:, :, None] - moved[:, None, :], axis=-1) + np.eye(m) * 1e9
    feasible = gap_m.min(axis=(1, 2)) >= config.min_separation_m
    agent, target, moved = agent[feasible], target[feasible], moved[feasible]
    joint = np.repeat(policy_action.reshape(1, m, 2), agent.size, axis=0)
    joint[np.arange(agent.size), agent] = offsets[agent, target]
    critic = model.policy.critic
    with th.no_grad():
        obs_t = th.as_tensor(np.repeat(obs[None], agent.size + 1, axis=0), dtype=th.float32)
        acts = np.concatenate([policy_action.reshape(1, -1), joint.reshape(agent.size, -1)]).astype(np.float32)
        q = critic.q1_forward(obs_t, th.as_tensor(acts)).squeeze(-1).numpy()
    value = _objective_mbit_per_j(np.concatenate([xy[None], moved]), ue, tx, config)
    returns = return_gains(xy, agent, ue[target], ue, tx, config, float(model.gamma))
    return q[1:] - q[0], value[1:] - value[0], returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="run directories (model.zip, spec.json)")
    parser.add_argument("--seed", type=int, default=100_000, help="reset seed of the first episode (default 100000)")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    rows = []
    for run in args.runs:
        spec_path = run / "spec.json"
        if not spec_path.is_file() or not (run / "model.zip").is_file():
            parser.error(f"{run} is not a finished run directory (no spec.json / model.zip)")
        spec = json.loads(spec_path.read_text())
        config = AeBSConfig.from_dict(spec["config"])
        if not (config.hint_residual_m > 0 and config.hint_snap_to_ue):
            parser.error(f"{run}: trained without hint_snap_to_ue, so its actions do not name UEs")
        model = load_model(spec["algo"], str(run / "model.zip"), "cpu")
        per_episode = []
        for k in range(args.episodes):
            critic_gain, true_gain, return_gain = candidate_gains(model, config, args.seed + k)
            order = np.argsort(-critic_gain)
            per_episode.append([spearmanr(critic_gain, true_gain).statistic,
                                spearmanr(critic_gain, return_gain).statistic,
                                spearmanr(return_gain, true_gain).statistic, true_gain[order[0]],
                                true_gain[order[:_TOP]].mean(), true_gain.mean(), true_gain.max(),
                                float(np.mean(true_gain > 0)), true_gain.size])
        rows.append(np.mean(per_episode, axis=0))
        print(f"{run}: " + ", ".join(f"{v:.3f}" for v in rows[-1]), flush=True)
    rows = np.array(rows)
    names = ["Spearman's rho (critic gain, true gain)", "Spearman's rho (critic gain, return gain)",
             "Spearman's rho (return gain, true gain)", "true gain of the critic's top choice (Mbit/J)",
             f"true gain of the critic's top {_TOP} (Mbit/J)", "true gain of the mean candidate (Mbit/J)",
             "true gain of the best candidate (Mbit/J)", "share of improving candidates", "candidates per state"]
    print(f"{len(args.runs)} runs x {args.episodes} episodes from reset seed {args.seed}; per run the mean over its "
          "episodes, then mean ± 95% t-interval over runs")
    print("| quantity | value |")
    print("|---|---|")
    for name, column in zip(names, rows.T):
        if len(column) > 1:
            summary = mean_confidence_interval(column)
            print(f"| {name} | {summary.mean:.3f} ± {summary.half_width:.3f} |")
        else:
            print(f"| {name} | {column[0]:.3f} |")


if __name__ == "__main__":
    main()
