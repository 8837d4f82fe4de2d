"""The keys every loss config shares: the base each algorithm's own schema extends (:mod:`cc_torchrl.algorithms`).

Below the algorithms, beside :mod:`~cc_torchrl.configs.ranges`: an algorithm's file imports its base from here,
and this module imports no algorithm (the registered names are read when a value is checked), so the algorithms
and the schemas import each other in one direction only.
"""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import MISSING

from cc_torchrl.configs.ranges import COUNT, NON_NEGATIVE, OneOf, Range, imported, ranged

__all__ = ["LossConfig"]


@dataclass
class LossConfig:
    """Keys shared by every loss."""

    name: str = ranged(MISSING, OneOf(imported("cc_torchrl.algorithms:ALGORITHMS")))  #: which loss: ddpg | td3 | sac | sd3 (or a registered one)
    gamma: float = ranged(0.99, Range(0, 1, high_open=True))  #: discount factor, in [0, 1)
    #: critic distance: l2 | l1 | smooth_l1
    loss_function: str = ranged("l2", OneOf(imported("cc_torchrl.objectives.common:LOSS_FUNCTIONS")))
    policy_delay: int = ranged(1, COUNT)  #: critic updates per actor (and target) update
    exploration_noise: float = ranged(0.1, NON_NEGATIVE)  #: Gaussian exploration std, fraction of the action scale
    #: n-step returns (TorchRL's MultiStep on each collected batch; the bootstrap discounted by gamma^n); 1: TD(0)
    n_step: int = ranged(1, COUNT)
