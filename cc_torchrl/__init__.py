"""cc_torchrl: off-policy continuous-control components on TorchRL."""

from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss

__version__ = "0.1.0"

__all__ = ["DDPGLoss", "TD3Loss", "SACLoss", "SD3Loss", "__version__"]
