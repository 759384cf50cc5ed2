"""Learning that deploys, in the local observation mode: the mixing learners reach the k-means layout's EE.

A small scenario (3 AeBSs, 30 fixed UEs on 1 km x 1 km, 20-step episodes, 50 m per step at most) with the
constructor defaults except a smaller network, batch and warm-up. Measured with these settings (deployment EE over
the 8 evaluation episodes, as a fraction of the k-means layout's EE; random layouts score 0.65 of k-means):
after 4,000 steps HCMIX-DDPG 1.01 / 0.91 / 1.04 and VDN-DDPG 0.97 / 1.01 / 0.87 on seeds 0 / 1 / 3; after 3,000
steps 0.83-0.99 and 0.86-1.13 on seeds 0-2.
"""

from __future__ import annotations

import pytest

from env import AeBSConfig, MultiAeBSJointEnv
from env.evaluation import evaluate_deployment_policy, reference_scores
from sb3_hcmix import HCMIXDDPG

LOCAL_CONFIG = AeBSConfig(n_aebs=3, n_ues=30, max_steps=20, area_m=1000.0, max_step_m=50.0, obs_mode="local")
KWARGS: dict = dict(learning_starts=500, batch_size=64, policy_kwargs=dict(net_arch=[32, 32]))
STEPS = 4_000
FRACTION_OF_KMEANS = 0.8


@pytest.mark.parametrize("mixer", ["hgcn", "vdn"])
@pytest.mark.parametrize("seed", [0, 1])
def test_mixing_learners_reach_the_kmeans_layout_in_the_local_mode(mixer: str, seed: int) -> None:
    model = HCMIXDDPG("MlpPolicy", MultiAeBSJointEnv(LOCAL_CONFIG), mixer=mixer, seed=seed, **KWARGS)
    model.learn(STEPS)
    refs = reference_scores(LOCAL_CONFIG, seed=10_000, n_episodes=8, optimizer_starts=None)
    result = evaluate_deployment_policy(model, LOCAL_CONFIG, n_episodes=8, seed=10_000)
    learned = float(result.deployment_ee_mbit_per_j.mean())
    kmeans, random = float(refs.kmeans_ee_mbit_per_j.mean()), float(refs.random_ee_mbit_per_j.mean())
    assert kmeans > random  # the scenario separates the references
    assert learned >= FRACTION_OF_KMEANS * kmeans, (
        f"{mixer} seed {seed}: deployment EE {learned:.2f} < {FRACTION_OF_KMEANS} x k-means {kmeans:.2f} "
        f"(random {random:.2f}) Mbit/J"
    )


# ---------------------------------------------------------------------------------------------- the residual preset
#: Issue 21's shipped variant on a case with clear roles: 4 AeBSs over 3 tight hotspots of 40 UEs, the best of 20
#: k-means-snapped restarts as the teacher and a 25 m residual around it. Measured with these settings on the 10
#: evaluation episodes (deployment EE, Mbit/J): the teacher (zero residual) 9.24, k-means snapped 7.82; the
#: "residual" preset after 4,000 steps 9.37 / 9.36 / 9.31 on seeds 0 / 1 / 2, the defaults 8.94 / 9.16 / 9.25.
RESIDUAL_CONFIG = AeBSConfig(n_aebs=4, n_ues=40, max_steps=20, ue_distribution="hotspots",
                             site_hint="kmeans_snapped_best", hint_residual_m=25.0, hint_restarts=20)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_residual_preset_improves_on_its_teacher_and_beats_kmeans_snapped(seed: int) -> None:
    import numpy as np

    from env.vec_env import make_aebs_vec_env
    from sb3_hcmix import VDNDDPG, get_preset

    kwargs = {**get_preset("residual", n_envs=4), "learning_starts": 500, "actor_learning_starts": 500}
    model = VDNDDPG("MlpPolicy", make_aebs_vec_env(RESIDUAL_CONFIG, 4, seed=seed), seed=seed, **kwargs)
    model.learn(4_000)
    learned = evaluate_deployment_policy(model, RESIDUAL_CONFIG, n_episodes=10, seed=100_000)
    teacher = evaluate_deployment_policy(lambda obs, env: np.zeros(env.action_space.shape, dtype=np.float32),
                                         RESIDUAL_CONFIG, n_episodes=10, seed=100_000)
    refs = reference_scores(RESIDUAL_CONFIG, seed=100_000, n_episodes=10, optimizer_starts=None)
    gain = learned.deployment_ee_mbit_per_j - teacher.deployment_ee_mbit_per_j  # paired per episode
    snapped = float(refs.kmeans_snapped_ee_mbit_per_j.mean())
    assert float(gain.mean()) > 0.03, f"seed {seed}: {float(gain.mean()):+.3f} Mbit/J over the teacher"
    assert float(learned.deployment_ee_mbit_per_j.mean()) > snapped + 1.0
