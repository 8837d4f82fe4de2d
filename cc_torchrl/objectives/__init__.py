"""The four loss modules, their shared base and their pure math."""

from cc_torchrl.objectives import functional
from cc_torchrl.objectives.common import ActorCriticLoss
from cc_torchrl.objectives.ddpg import DDPGLoss
from cc_torchrl.objectives.sac import SACLoss
from cc_torchrl.objectives.sd3 import SD3_BETA, PairSoftUpdate, SD3Loss, SD3Policy, sd3_beta
from cc_torchrl.objectives.targets import ForeachSoftUpdate
from cc_torchrl.objectives.td3 import TD3Loss

__all__ = [
    "ActorCriticLoss",
    "DDPGLoss",
    "TD3Loss",
    "SACLoss",
    "SD3Loss",
    "SD3Policy",
    "PairSoftUpdate",
    "ForeachSoftUpdate",
    "SD3_BETA",
    "sd3_beta",
    "functional",
]
