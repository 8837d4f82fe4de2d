"""The update step, the training loop, evaluation, checkpoints and the builders."""

from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_policy, build_target_updater
from cc_torchrl.trainers.evaluation import evaluate
from cc_torchrl.trainers.health import HealthMonitor
from cc_torchrl.trainers.loop import ConfigError, TrainingInterrupted, train
from cc_torchrl.trainers.update import NonFiniteError, UpdateStep

__all__ = [
    "UpdateStep",
    "train",
    "evaluate",
    "ConfigError",
    "NonFiniteError",
    "TrainingInterrupted",
    "HealthMonitor",
    "build_loss",
    "build_policy",
    "build_optimizers",
    "build_target_updater",
]
