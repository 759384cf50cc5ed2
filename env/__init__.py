"""Multi-AeBS energy-efficiency deployment environment (docs/MODEL.md).

``MultiAeBSParallelEnv`` is the PettingZoo ParallelEnv (one agent per AeBS); ``MultiAeBSJointEnv`` the same
simulation as one Gymnasium env; ``gymnasium.make("env:MultiAeBS-v0", n_aebs=..., ...)`` builds the latter in any
interpreter (importing this package registers ``MultiAeBS-v0``). This package never imports ``sb3_hcmix``: the joint
env's ``joint_layout`` is a plain dict of the sizes the plugin's ``JointLayout`` reads.
"""

from env.config import PC_MODES, SCENARIOS, AeBSConfig
from env.joint_env import MultiAeBSJointEnv
from env.parallel_env import MultiAeBSParallelEnv
from env.registration import ENV_ID, register_envs

register_envs()


def parallel_env(config: AeBSConfig | None = None, render_mode: str | None = None) -> MultiAeBSParallelEnv:
    """PettingZoo-style constructor (``from env import parallel_env``)."""
    return MultiAeBSParallelEnv(config, render_mode=render_mode)


__all__ = [
    "AeBSConfig",
    "ENV_ID",
    "MultiAeBSJointEnv",
    "MultiAeBSParallelEnv",
    "PC_MODES",
    "SCENARIOS",
    "parallel_env",
    "register_envs",
]
