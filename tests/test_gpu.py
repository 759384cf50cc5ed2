"""The GPU path (issue 9): every learner trains and deploys with ``device="cuda"``. Skipped without CUDA."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from env import AeBSConfig
from env.evaluation import evaluate_deployment_policy
from experiments.algorithms import ALGOS, PER_AGENT_SLOT_ALGOS, build_model

pytestmark = pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")

TINY = AeBSConfig(n_aebs=3, n_ues=20, max_steps=10)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_learner_trains_and_deploys_on_cuda(algo) -> None:
    hp = {"learning_starts": 40, "batch_size": 32, "buffer_size": 2_000, "net_arch": [32, 32]}
    if algo == "iddpg":
        hp["learning_starts"] *= TINY.n_aebs
    if algo == "ippo":  # on-policy: a rollout instead of a warm-up and a replay buffer
        hp = {"n_steps": 20, "batch_size": 30, "net_arch": [32, 32]}
    per_agent = algo in PER_AGENT_SLOT_ALGOS
    model = build_model(algo, TINY, hp, seed=0, n_envs=1 if per_agent else 4, device="cuda")
    assert model.device.type == "cuda"
    model.learn(120 * (TINY.n_aebs if per_agent else 1))
    assert model._n_updates > 0
    # every parameter and buffer stayed on the device: nothing was created on the CPU during training
    for module in (model.policy,):
        assert {p.device.type for p in module.parameters()} == {"cuda"}
        assert {b.device.type for b in module.buffers()} <= {"cuda"}
    result = evaluate_deployment_policy(model, TINY, n_episodes=2, seed=100)
    assert np.all(np.isfinite(result.deployment_ee_mbit_per_j))


def test_cuda_and_cpu_predict_the_same_actions() -> None:
    model = build_model("hcmix", TINY, {"learning_starts": 10, "net_arch": [16]}, seed=1, device="cpu")
    obs = model.get_env().reset()
    cpu_action, _ = model.predict(obs, deterministic=True)
    model.policy.to("cuda")
    model.device = th.device("cuda")
    cuda_action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(cuda_action, cpu_action, atol=1e-5)
