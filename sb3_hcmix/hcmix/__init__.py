"""HCMIX-DDPG, QMIX-DDPG and VDN-DDPG (sb3-contrib layout)."""

from sb3_hcmix.hcmix.export import AgentActor, agent_actor, export_actor
from sb3_hcmix.hcmix.hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG
from sb3_hcmix.hcmix.policies import FactoredActor, FactoredCritic, HCMIXPolicy, MlpPolicy

__all__ = [
    "HCMIXDDPG",
    "QMIXDDPG",
    "VDNDDPG",
    "AgentActor",
    "FactoredActor",
    "FactoredCritic",
    "HCMIXPolicy",
    "MlpPolicy",
    "agent_actor",
    "export_actor",
]
