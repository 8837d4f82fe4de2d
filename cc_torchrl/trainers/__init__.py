"""The update step, the training loop, evaluation, checkpoints and the builders."""

from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_policy, build_target_updater
from cc_torchrl.trainers.evaluation import evaluate
from cc_torchrl.trainers.loop import ConfigError, train
from cc_torchrl.trainers.update import UpdateStep

__all__ = [
    "UpdateStep",
    "train",
    "evaluate",
    "ConfigError",
    "build_loss",
    "build_policy",
    "build_optimizers",
    "build_target_updater",
]
