"""Can the residual learner's critic resolve the slope at all? Its architecture fitted to exact rewards by regression.

The residual learners of issue 21 end level with their teacher, and their critics' action gradients at the
teacher's sites point uphill only weakly (cosine +0.2 to +0.35 with the objective's position gradient,
docs/ALGORITHMS.md "Why the residual learner does not refine"). This script separates the critic's architecture
from the reinforcement-learning loop that feeds it. It builds an untrained VDN-DDPG on the residual config and fits
its critic, Q_tot(s, a) = sum_i Q_i(o_i, a_i), by plain regression (gamma = 0, no bootstrap, no actor) to the exact
reward of one step:

- the states: every AeBS hovering on its hinted site, at the end of the zero residual's episode of reset seeds
  0 .. ``--states`` − 1 (the training episodes' layouts, transmit powers and sites); with ``--state-sigma`` > 0,
  one env step later, each AeBS moved off its site by a residual drawn from N(0, state_sigma), as the policy's
  own residuals move it in training;
- with ``--resample-ues`` every reset seed draws its own uniform UE layout, so the evaluation episodes' layouts
  are ones the critic never saw;
- the actions: ``--actions`` joint residuals per state, each coordinate drawn from N(0, ``--sigma``) and clipped
  to [-1, 1] (0.1 is the learners' exploration noise);
- the reward: what the env's step would pay, the objective in Mbit/J of the moved layout at the realised speed.
  C4 is not applied (moves within a 25 m leash of sites at least ``min_separation_m`` apart rarely collide).

Then, on the evaluation episodes (reset seeds from 100000, never fitted on), it measures the fitted critic at the
teacher's sites exactly as ``benchmarks/critic_vs_simulator.py`` measures a trained one: the cosine of its action
gradient with the objective's position gradient, and the true gain of 5 m along each. Each of ``--runs`` runs
draws its own actions and initialises its own critic (seeds 0, 1, ...); mean ± 95% t-interval over runs.

    python benchmarks/critic_regression.py --sigma 0.1 1.0
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from critic_vs_simulator import _objective_mbit_per_j, slope_alignment  # noqa: E402
from paired_references import zero_residual_ee  # noqa: E402

from env import AeBSConfig, MultiAeBSJointEnv  # noqa: E402
from env.config import OBJECTIVES  # noqa: E402
from env.evaluation import evaluate_deployment_policy  # noqa: E402
from env.evaluation.statistics import mean_confidence_interval  # noqa: E402
from env.simulator import residual_to_move  # noqa: E402
from sb3_hcmix import HCMIXDDPG  # noqa: E402

#: The residual learner's env (docs/ALGORITHMS.md, "The residual learner on the better teacher").
CONFIG = AeBSConfig(site_hint="kmeans_snapped_best", hint_residual_m=25.0)


def dataset(config: AeBSConfig, n_states: int, n_actions: int, sigma: float, rng: np.random.Generator,
            state_sigma: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joint observations, joint actions, rewards) of ``n_actions`` residuals from each of ``n_states`` states;
    ``state_sigma`` > 0: each state is one env step off the sites, by residuals drawn from N(0, state_sigma)."""
    obs_rows, act_rows, rewards = [], [], []
    for seed in range(n_states):
        env = MultiAeBSJointEnv(config)
        obs, _ = env.reset(seed=seed)
        zero = np.zeros(env.action_space.shape, dtype=np.float32)
        for _ in range(config.max_steps - 1):  # the AeBSs reach their sites long before; the last step is below
            obs, *_ = env.step(zero)
        off = np.clip(rng.normal(0.0, state_sigma, zero.shape), -1.0, 1.0).astype(np.float32) if state_sigma else zero
        obs, *_ = env.step(off)
        sim = env.sim
        actions = np.clip(rng.normal(0.0, sigma, (n_actions, config.n_aebs, 2)), -1.0, 1.0)
        move = residual_to_move(config, sim.aebs_xy, sim.site_xy, actions) * config.max_step_m
        moved = np.clip(sim.aebs_xy + move, 0.0, config.area_m)
        speed = np.linalg.norm(moved - sim.aebs_xy, axis=-1) / config.dt_s
        rewards.append(_objective_mbit_per_j(moved, sim.ue_xy, sim.tx_power_w, config, speed))
        obs_rows.append(np.repeat(obs[None], n_actions, axis=0))
        act_rows.append(actions.reshape(n_actions, -1))
    return (np.concatenate(obs_rows).astype(np.float32), np.concatenate(act_rows).astype(np.float32),
            np.concatenate(rewards).astype(np.float32))


def fit_critic(config: AeBSConfig, data: tuple[np.ndarray, np.ndarray, np.ndarray], steps: int, batch_size: int,
               seed: int) -> tuple[HCMIXDDPG, float]:
    """A VDN-DDPG with the learners' defaults whose critic is fitted to ``data`` by ``steps`` Adam steps on MSE
    minibatches; returns it and the final mean squared error over the data."""
    model = HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(config), mixer="vdn", seed=seed)
    critic = model.policy.critic
    obs, act, reward = (th.as_tensor(x) for x in data)
    gen = th.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = th.randint(0, reward.numel(), (batch_size,), generator=gen)
        loss = th.nn.functional.mse_loss(critic.q1_forward(obs[idx], act[idx]).squeeze(-1), reward[idx])
        critic.optimizer.zero_grad()
        loss.backward()
        critic.optimizer.step()
    with th.no_grad():
        mse = float(th.mean((critic.q1_forward(obs, act).squeeze(-1) - reward) ** 2))
    return model, mse


def fit_actor(model: HCMIXDDPG, observations: np.ndarray, steps: int, batch_size: int, seed: int) -> None:
    """DDPG's actor update against the fitted (frozen) critic, ``steps`` Adam steps on minibatches of
    ``observations``, with the model's penalty on the pre-tanh actions (``actor_reg_coef``)."""
    obs = th.as_tensor(observations)
    gen = th.Generator().manual_seed(seed)
    actor, critic = model.policy.actor, model.policy.critic
    for _ in range(steps):
        batch = obs[th.randint(0, obs.shape[0], (batch_size,), generator=gen)]
        pre_tanh = actor.forward_preactivation(batch)
        loss = model.actor_q_loss(critic.q1_forward(batch, th.tanh(pre_tanh).flatten(1)))
        loss = loss + model.actor_reg_coef * pre_tanh.pow(2).mean()
        actor.optimizer.zero_grad()
        loss.backward()
        actor.optimizer.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.1, 1.0], help="spreads of the residuals")
    parser.add_argument("--states", type=int, default=100)
    parser.add_argument("--actions", type=int, default=200, help="residuals per state")
    parser.add_argument("--steps", type=int, default=20_000, help="Adam steps of the fit")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--state-sigma", type=float, default=0.0,
                        help="> 0: the states one step off the sites, by residuals of this spread (0: on the sites)")
    parser.add_argument("--actor-steps", type=int, default=0,
                        help="> 0: also train the actor against the fitted critic and evaluate its policy")
    parser.add_argument("--actor-reg", type=float, default=None,
                        help="the actor's penalty on its squared pre-tanh action (default: the model's "
                             "actor_reg_coef): a pull towards the zero residual, the teacher")
    parser.add_argument("--objective", choices=OBJECTIVES, default="ee", help="the env's objective (default ee)")
    parser.add_argument("--resample-ues", action="store_true",
                        help="a fresh uniform UE layout per reset seed: fitted on 100 layouts, measured on unseen ones")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes from reset seed 100000")
    args = parser.parse_args()
    if args.actor_reg is not None and not args.actor_reg >= 0.0:
        parser.error(f"--actor-reg must be >= 0, got {args.actor_reg}")
    if args.actor_steps < 0:
        parser.error(f"--actor-steps must be >= 0, got {args.actor_steps}")
    for name in ("states", "actions", "steps", "batch_size", "runs", "episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(not 0.0 < s for s in args.sigma):
        parser.error(f"--sigma must be > 0, got {args.sigma}")
    if not args.state_sigma >= 0.0:
        parser.error(f"--state-sigma must be >= 0, got {args.state_sigma}")
    th.set_num_threads(1)
    config = CONFIG.replace(objective=args.objective, resample_ues=args.resample_ues)
    layouts = ", a fresh UE layout per reset seed" if args.resample_ues else ""
    pull = "" if args.actor_reg is None else f" with actor_reg_coef={args.actor_reg:g}"
    states = f"one step of N(0, {args.state_sigma:g}) residuals off them" if args.state_sigma else "on the sites"
    print(f"objective {args.objective}{layouts}: VDN critic fitted by regression to exact one-step rewards: "
          f"{args.states} states x {args.actions} residuals, {args.steps} Adam steps of {args.batch_size}; at the "
          f"teacher's sites of {args.episodes} evaluation episodes; actor {args.actor_steps} steps{pull}; states "
          f"{states}; mean ± 95% t-interval over {args.runs} runs")
    policy_columns = (" | its policy: deployment EE | coverage | Jain's index | 5th pct rate (Mbit/s) "
                      "| run − zero residual, paired") if args.actor_steps else ""
    print("| residual spread σ | fit RMSE (Mbit/J) | reward std (Mbit/J) | cosine | share positive "
          f"| 5 m along the critic's gradient | 5 m along the EE's{policy_columns} | CPU s per run |")
    print("|---|---|---|---|---|---|---|" + "---|" * (5 if args.actor_steps else 0) + "---|")
    zero = zero_residual_ee(config, list(range(100_000, 100_000 + args.episodes))) if args.actor_steps else None
    for sigma in args.sigma:
        rows, cpu = [], []
        for run in range(args.runs):
            t0 = time.process_time()
            data = dataset(config, args.states, args.actions, sigma, np.random.default_rng(run), args.state_sigma)
            model, mse = fit_critic(config, data, args.steps, args.batch_size, run)
            per_episode = [slope_alignment(model, config, 100_000 + k, at_teacher=True) for k in range(args.episodes)]
            per_aebs = np.concatenate(per_episode)
            rows.append([np.sqrt(mse), float(np.std(data[2])), per_aebs[:, 0].mean(), np.mean(per_aebs[:, 0] > 0),
                         per_aebs[:, 1].mean(), per_aebs[:, 2].mean()])
            if args.actor_steps:
                if args.actor_reg is not None:
                    model.actor_reg_coef = args.actor_reg
                fit_actor(model, data[0], args.actor_steps, args.batch_size, run)
                result = evaluate_deployment_policy(model, config, n_episodes=args.episodes, seed=100_000)
                ee = np.asarray(result.deployment_ee_mbit_per_j)
                rows[-1] += [ee.mean(), *(float(np.mean(getattr(result, f"deployment_{k}")))
                                          for k in ("coverage", "jain_index", "p5_rate_mbps")),
                             float(np.mean(ee - zero))]
            cpu.append(time.process_time() - t0)
        cells = []
        patterns = ("{:.4f}", "{:.4f}", "{:+.2f}", "{:.0%}", "{:+.4f}", "{:+.4f}")
        if args.actor_steps:
            patterns += ("{:.3f}", "{:.1%}", "{:.2f}", "{:.1f}", "{:+.3f}")
        for column, pattern in zip(np.array(rows).T, patterns, strict=True):
            s = mean_confidence_interval(column)
            cells.append(f"{pattern.format(s.mean)} ± {pattern.format(s.half_width).lstrip('+')}")
        print(f"| {sigma:g} | {' | '.join(cells)} | {np.mean(cpu):.0f} |", flush=True)


if __name__ == "__main__":
    main()
