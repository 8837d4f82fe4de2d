"""Small losses and update steps of each algorithm, for the update step's tests."""

from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives import DDPGLoss, PairSoftUpdate, SACLoss, SD3Loss, TD3Loss
from cc_torchrl.trainers import UpdateStep
from cc_torchrl.trainers.builders import build_optimizers
from tests.objectives.helpers import SPEC, critics, deterministic_actor, stochastic_actor

OPTIM = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}


def make_loss(name):
    """``ddpg``, ``td3``, ``sac`` or ``sd3`` on the tests' small networks."""
    if name == "ddpg":
        return DDPGLoss(deterministic_actor(), critics(1)[0])
    if name == "td3":
        return TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    if name == "sac":
        return SACLoss(stochastic_actor(), critics(2), action_spec=SPEC)
    return SD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC, num_samples=4)


def make_step(loss, **kwargs):
    """The pipeline's optimizers and a soft target update (SD3's pair by pair) around ``loss``."""
    updater = (PairSoftUpdate if isinstance(loss, SD3Loss) else SoftUpdate)(loss, tau=0.1)
    return UpdateStep(loss, build_optimizers(loss, OPTIM), updater, **kwargs)
