"""Does a trained critic prefer what the simulator prefers? Its ranking of moves against the simulator's gains.

An actor trained by DDPG follows its critic: locally, along the critic's action gradient, and (had it a way to
compare candidates) globally, towards the critic's best candidate. The learners of issue 21 neither refine their
teacher's layout within their leash nor relocate an AeBS onto a distant group of UEs (docs/ALGORITHMS.md). This
script measures whether their critics could lead them there, at the last state of each deterministic evaluation
episode, for each run directory (a learner with a Q critic: a mixing learner, or the joint DDPG / TD3, trained with
residual actions, ``hint_residual_m`` = R).

Runs with ``hint_snap_to_ue`` (an action names a UE): the ranking of distant candidates. For every AeBS i and every
UE j within R per axis of i's hinted site, the candidate joint action is the policy's own with agent i's action
replaced by the one that names UE j. The critic's gain is Q_tot(s, candidate) − Q_tot(s, policy); the true gain is
the hover objective with AeBS i moved onto UE j, the others where they are, minus the objective now (candidates
closer than ``min_separation_m`` to another AeBS, which the env would revert, are left out). The critic values a
discounted return, and a relocation costs EE on the way, so the script also computes the return gain: the
discounted sum of the rewards (the objective in Mbit/J, flight power included) while AeBS i flies to UE j as the
env flies it (at most ``max_step_m`` per axis and step) and then hovers for ever, minus hovering where it is, with
the model's gamma. Per run, over the episodes: Spearman's rank correlation of the critic's gain with the true gain
and with the return gain, and of the two, the true gain of the critic's top choice and of its top 10, against the
mean candidate's and the best one's, and the share of improving candidates.

Runs without it (an action is an offset within R of the site): the local slope, at the layout the policy ends on
and at the teacher's sites (the zero residual's, where the actor started: a trained actor sits where its critic is
flat, so the first is the critic's maximum). For every AeBS, the critic's gradient with respect to its action (the
position moves by R times the action) against the gradient of the hover objective with respect to its position
(central differences of 1 m). Per run, over the AeBSs and episodes: the
mean cosine of the two, the share of AeBSs where it is positive, and the true gain of moving that AeBS 5 m along
the critic's gradient against 5 m along the objective's own; and how far from its hinted site the policy leaves an
AeBS.

    python benchmarks/critic_vs_simulator.py results/snap1000-vdn/runs/*/vdn-*/seed* --episodes 10

(docs/ALGORITHMS.md, "Hypothesis: a pointer over the UEs" and "Why the residual learner does not refine", has the
commands that train those runs.)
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


def _final_state(model, config: AeBSConfig, seed: int, at_teacher: bool = False
                 ) -> tuple[MultiAeBSJointEnv, np.ndarray, np.ndarray]:
    """The env after the deterministic episode of reset ``seed``, its last observation and the joint action there,
    (M, 2): the policy's, or with ``at_teacher`` the zero residual's (every AeBS on its hinted site, where the actor
    started from)."""
    env = MultiAeBSJointEnv(config)
    obs, _ = env.reset(seed=seed)

    def act(o: np.ndarray) -> np.ndarray:
        if at_teacher:
            return np.zeros(env.action_space.shape, dtype=np.float32)
        return np.asarray(model.predict(o, deterministic=True)[0], dtype=np.float32)

    for _ in range(config.max_steps):
        obs, _, terminated, truncated, _ = env.step(act(obs))
        if terminated or truncated:
            break
    return env, obs, act(obs).reshape(config.n_aebs, 2)


def candidate_gains(model, config: AeBSConfig, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(critic gain, true gain, return gain) of every feasible single relocation at the end of the episode of reset
    ``seed``."""
    env, obs, policy_action = _final_state(model, config, seed)
    sim = env.sim
    xy, ue, tx, sites = sim.aebs_xy.copy(), sim.ue_xy, sim.tx_power_w, sim.site_xy
    m = config.n_aebs
    offsets = (ue[None, :, :] - sites[:, None, :]) / config.hint_residual_m  # (M, U, 2): the action naming UE j
    agent, target = np.nonzero(np.all(np.abs(offsets) <= 1.0, axis=-1))
    moved = np.repeat(xy[None], agent.size, axis=0)
    moved[np.arange(agent.size), agent] = ue[target]
    gap_m = np.linalg.norm(moved[:, :, None] - moved[:, None, :], axis=-1) + np.eye(m) * 1e9
    feasible = gap_m.min(axis=(1, 2)) >= config.min_separation_m
    agent, target, moved = agent[feasible], target[feasible], moved[feasible]
    joint = np.repeat(policy_action[None], agent.size, axis=0)
    joint[np.arange(agent.size), agent] = offsets[agent, target]
    with th.no_grad():
        obs_t = th.as_tensor(np.repeat(obs[None], agent.size + 1, axis=0), dtype=th.float32)
        acts = np.concatenate([policy_action.reshape(1, -1), joint.reshape(agent.size, -1)]).astype(np.float32)
        q = model.policy.critic.q1_forward(obs_t, th.as_tensor(acts)).squeeze(-1).numpy()
    value = _objective_mbit_per_j(np.concatenate([xy[None], moved]), ue, tx, config)
    returns = return_gains(xy, agent, ue[target], ue, tx, config, float(model.gamma))
    return q[1:] - q[0], value[1:] - value[0], returns


_PROBE_M = 1.0  #: half-step of the central differences of the objective
_STEP_M = 5.0  #: the local move whose true gain is reported


def slope_alignment(model, config: AeBSConfig, seed: int, at_teacher: bool = False) -> np.ndarray:
    """(M, 4) per AeBS at the end of the episode of reset ``seed`` (flown by the policy, or with ``at_teacher`` by
    the zero residual): the cosine of the critic's action gradient with the objective's position gradient, the
    true gains (Mbit/J) of moving it ``_STEP_M`` along each, and the distance (m) from its hinted site."""
    env, obs, policy_action = _final_state(model, config, seed, at_teacher)
    sim = env.sim
    xy, ue, tx = sim.aebs_xy.copy(), sim.ue_xy, sim.tx_power_w
    m = config.n_aebs
    action = th.as_tensor(policy_action.reshape(1, -1), dtype=th.float32).requires_grad_(True)
    model.policy.critic.q1_forward(th.as_tensor(obs[None], dtype=th.float32), action).sum().backward()
    critic_grad = action.grad.numpy().reshape(m, 2)  # d position = R d action: the same direction
    probes = np.repeat(xy[None], 4 * m, axis=0)  # AeBS i, axis c, sign: +x, -x, +y, -y
    for i in range(m):
        for c in range(2):
            probes[4 * i + 2 * c, i, c] += _PROBE_M
            probes[4 * i + 2 * c + 1, i, c] -= _PROBE_M
    value = _objective_mbit_per_j(probes, ue, tx, config).reshape(m, 2, 2)
    true_grad = (value[..., 0] - value[..., 1]) / (2 * _PROBE_M)
    norm = np.linalg.norm(critic_grad, axis=1) * np.linalg.norm(true_grad, axis=1)
    cosine = np.divide(np.sum(critic_grad * true_grad, axis=1), norm, out=np.zeros(m), where=norm > 0)
    steps = []
    for grad in (critic_grad, true_grad):
        unit = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-300)
        moved = np.repeat(xy[None], m, axis=0)
        moved[np.arange(m), np.arange(m)] += _STEP_M * unit
        steps.append(_objective_mbit_per_j(moved, ue, tx, config) - _objective_mbit_per_j(xy, ue, tx, config))
    return np.stack([cosine, *steps, np.linalg.norm(xy - sim.site_xy, axis=1)], axis=1)


def _print_table(names: list[str], rows: np.ndarray) -> None:
    print("| quantity | value |")
    print("|---|---|")
    for name, column in zip(names, rows.T):
        if len(column) > 1:
            summary = mean_confidence_interval(column)
            print(f"| {name} | {summary.mean:.3f} ± {summary.half_width:.3f} |")
        else:
            print(f"| {name} | {column[0]:.3f} |")


def _ranking_row(model, config: AeBSConfig, seed: int) -> list[float]:
    critic_gain, true_gain, return_gain = candidate_gains(model, config, seed)
    order = np.argsort(-critic_gain)
    return [spearmanr(critic_gain, true_gain).statistic, spearmanr(critic_gain, return_gain).statistic,
            spearmanr(return_gain, true_gain).statistic, true_gain[order[0]], true_gain[order[:_TOP]].mean(),
            true_gain.mean(), true_gain.max(), float(np.mean(true_gain > 0)), true_gain.size]


_RANKING = ["Spearman's rho (critic gain, true gain)", "Spearman's rho (critic gain, return gain)",
            "Spearman's rho (return gain, true gain)", "true gain of the critic's top choice (Mbit/J)",
            f"true gain of the critic's top {_TOP} (Mbit/J)", "true gain of the mean candidate (Mbit/J)",
            "true gain of the best candidate (Mbit/J)", "share of improving candidates", "candidates per state"]


def _slope_row(model, config: AeBSConfig, seed: int) -> list[float]:
    row, distance = [], 0.0
    for at_teacher in (False, True):
        per_aebs = slope_alignment(model, config, seed, at_teacher)
        row += [per_aebs[:, 0].mean(), float(np.mean(per_aebs[:, 0] > 0)), per_aebs[:, 1].mean(),
                per_aebs[:, 2].mean()]
        if not at_teacher:
            distance = float(per_aebs[:, 3].mean())
    return row + [distance]


_SLOPE = [f"{where}: {quantity}" for where in ("at the policy's layout", "at the teacher's sites") for quantity in (
    "cosine of the critic's gradient with the objective's", "share of AeBSs with a positive cosine",
    f"true gain of {_STEP_M:g} m along the critic's gradient (Mbit/J, per AeBS)",
    f"true gain of {_STEP_M:g} m along the objective's gradient (Mbit/J, per AeBS)")] + [
    "where the policy ends: mean distance of an AeBS from its hinted site (m)"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="run directories (model.zip, spec.json)")
    parser.add_argument("--seed", type=int, default=100_000, help="reset seed of the first episode (default 100000)")
    parser.add_argument("--episodes", type=int, default=5)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    rows, kinds = [], set()
    for run in args.runs:
        spec_path = run / "spec.json"
        if not spec_path.is_file() or not (run / "model.zip").is_file():
            parser.error(f"{run} is not a finished run directory (no spec.json / model.zip)")
        spec = json.loads(spec_path.read_text())
        config = AeBSConfig.from_dict(spec["config"])
        if config.hint_residual_m <= 0:
            parser.error(f"{run}: trained without residual actions (hint_residual_m=0)")
        kinds.add(config.hint_snap_to_ue)
        if len(kinds) > 1:
            parser.error("the runs mix snapped and unsnapped residuals: pass one kind at a time")
        model = load_model(spec["algo"], str(run / "model.zip"), "cpu")
        row = _ranking_row if config.hint_snap_to_ue else _slope_row
        rows.append(np.mean([row(model, config, args.seed + k) for k in range(args.episodes)], axis=0))
        print(f"{run}: " + ", ".join(f"{v:.3f}" for v in rows[-1]), flush=True)
    print(f"{len(args.runs)} runs x {args.episodes} episodes from reset seed {args.seed}; per run the mean over its "
          "episodes, then mean ± 95% t-interval over runs")
    _print_table(_RANKING if kinds.pop() else _SLOPE, np.array(rows))


if __name__ == "__main__":
    main()
