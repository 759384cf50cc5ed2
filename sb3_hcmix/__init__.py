"""Value-factorised multi-agent DDPG (HCMIX/QMIX/VDN-DDPG) for Stable-Baselines3.

The plugin core (this module, ``hcmix/``, ``mixers``, ``layout``, ``wrappers``, ``callbacks``) never imports the
AeBS env package ``env``: it runs on any joint env exposing ``joint_layout``, e.g. a PettingZoo ``ParallelEnv`` wrapped
in :class:`sb3_hcmix.wrappers.ParallelJointEnv`.
"""

from sb3_hcmix.callbacks import EpisodeInfoLogger
from sb3_hcmix.hcmix import HCMIXDDPG, QMIXDDPG, VDNDDPG, HCMIXPolicy, export_actor
from sb3_hcmix.layout import JointLayout
from sb3_hcmix.mixers import MIXER_NAMES, MIXERS, HGCNMixer, Mixer, QMixer, VDNMixer, make_mixer
from sb3_hcmix.presets import PRESETS, get_preset
from sb3_hcmix.utils import set_torch_threads

__version__ = "0.1.0"

__all__ = [
    "HCMIXDDPG",
    "QMIXDDPG",
    "VDNDDPG",
    "HCMIXPolicy",
    "EpisodeInfoLogger",
    "JointLayout",
    "export_actor",
    "MIXER_NAMES",
    "MIXERS",
    "Mixer",
    "HGCNMixer",
    "QMixer",
    "VDNMixer",
    "make_mixer",
    "PRESETS",
    "get_preset",
    "set_torch_threads",
]
