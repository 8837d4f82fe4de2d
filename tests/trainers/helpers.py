"""Small losses and update steps of each algorithm, for the tests of the update step, the fast paths and the
non-finite checks."""

from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives import DDPGLoss, PairSoftUpdate, SACLoss, SD3Loss, TD3Loss
from cc_torchrl.trainers import UpdateStep
from cc_torchrl.trainers.builders import build_optimizers
from tests.objectives.helpers import SPEC, critics, deterministic_actor, stochastic_actor

OPTIM = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}


def make_loss(name, seed=0, alpha_init=1.0):
    """``ddpg``, ``td3``, ``sac`` or ``sd3`` on the tests' small networks: the actor's weights from ``seed``, the
    critics' from ``seed + 1``; ``alpha_init``: SAC's initial temperature."""
    if name == "ddpg":
        return DDPGLoss(deterministic_actor(seed=seed), critics(1, seed=seed + 1)[0])
    if name == "td3":
        return TD3Loss(deterministic_actor(seed=seed), critics(2, seed=seed + 1), action_spec=SPEC)
    if name == "sac":
        return SACLoss(stochastic_actor(seed=seed), critics(2, seed=seed + 1), action_spec=SPEC, alpha_init=alpha_init)
    return SD3Loss(deterministic_actor(seed=seed), critics(1, seed=seed + 1)[0], action_spec=SPEC, num_samples=4)


def make_step(loss, **kwargs):
    """The pipeline's optimizers and a soft target update (SD3's pair by pair) around ``loss``."""
    updater = (PairSoftUpdate if isinstance(loss, SD3Loss) else SoftUpdate)(loss, tau=0.1)
    return UpdateStep(loss, build_optimizers(loss, OPTIM), updater, **kwargs)
