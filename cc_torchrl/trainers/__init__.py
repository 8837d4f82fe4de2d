"""The update step, the training loop, evaluation, checkpoints and the builders.

The names below are imported on first use (:pep:`562`): ``cc-train`` imports
:mod:`cc_torchrl.trainers.signals` before anything heavy, to keep a signal that arrives while
torch is imported.
"""

from cc_torchrl._lazy import lazy_exports

#: name -> the module it comes from
_EXPORTS = {
    "UpdateStep": "cc_torchrl.trainers.update",
    "NonFiniteError": "cc_torchrl.trainers.update",
    "train": "cc_torchrl.trainers.loop",
    "TrainingInterrupted": "cc_torchrl.trainers.loop",
    "evaluate": "cc_torchrl.trainers.evaluation",
    "HealthMonitor": "cc_torchrl.trainers.health",
    "build_loss": "cc_torchrl.trainers.builders",
    "build_policy": "cc_torchrl.trainers.builders",
    "build_optimizers": "cc_torchrl.trainers.builders",
    "build_target_updater": "cc_torchrl.trainers.builders",
}

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
