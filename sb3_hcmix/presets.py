"""Named hyperparameter sets for :class:`sb3_hcmix.HCMIXDDPG` (and QMIX/VDN-DDPG).

- ``"paper"``: Table 2 of He et al. (2023): per-agent networks [64, 64] ReLU, Adam 0.01 for actor and critic,
  soft-update rate 0.5, epsilon-greedy 0.1, replay memory 10,000, batch 256. The paper gives no discount, noise or
  warm-up; those are this package's defaults.
- ``"default"``: exactly the constructor defaults of :class:`sb3_hcmix.HCMIXDDPG` (a test keeps them equal): Adam
  1e-3, FACMAC's target rate tau 0.001 and gradient-norm clipping 0.5, gamma 0.99, buffer 100k, batch 256, Gaussian
  noise 0.1, 1,000 warm-up steps, a gradient step per env step. :func:`sb3_hcmix.algorithms.build_model` uses the
  same values for every algorithm (docs/ALGORITHMS.md says why these).

The paper's preset leaves what Table 2 does not name (gradient clipping among them) at these defaults.

Usage::

    model = HCMIXDDPG("MlpPolicy", env, **get_preset("paper"))
"""

from __future__ import annotations

import copy
from typing import Any

from torch import nn

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "learning_rate": 0.01,
        "tau": 0.5,
        "epsilon": 0.1,
        "buffer_size": 10_000,
        "batch_size": 256,
        "gamma": 0.99,
        "learning_starts": 1_000,
        "action_noise_sigma": 0.1,
        "policy_kwargs": {"net_arch": [64, 64], "activation_fn": nn.ReLU},
    },
    "default": {
        "learning_rate": 1e-3,
        "tau": 0.001,
        "epsilon": 0.0,
        "buffer_size": 100_000,
        "batch_size": 256,
        "gamma": 0.99,
        "learning_starts": 1_000,
        "train_freq": 1,
        "gradient_steps": 1,
        "action_noise_sigma": 0.1,
        "max_grad_norm": 0.5,
        "policy_kwargs": {"net_arch": [64, 64], "activation_fn": nn.ReLU},
    },
}


def get_preset(name: str) -> dict[str, Any]:
    """A fresh copy of the keyword arguments of a named preset.

    :param name: ``"paper"`` or ``"default"``.
    :return: Keyword arguments accepted by :class:`sb3_hcmix.HCMIXDDPG` (a deep copy: safe to modify).
    :raises ValueError: On an unknown name.
    """
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return copy.deepcopy(PRESETS[name])
