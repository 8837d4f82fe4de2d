"""TD3 for the pipeline: delayed actor updates, target smoothing in fractions of the action scale."""

from __future__ import annotations

from dataclasses import dataclass

from cc_torchrl.algorithms import register
from cc_torchrl.algorithms.spec import AlgorithmSpec
from cc_torchrl.configs.loss import LossConfig
from cc_torchrl.configs.ranges import COUNT, NON_NEGATIVE, ranged

__all__ = ["TD3LossConfig", "TD3"]


@dataclass
class TD3LossConfig(LossConfig):
    name: str = "td3"
    policy_delay: int = 2
    num_qvalue_nets: int = ranged(2, COUNT)  #: critics in the ensemble
    policy_noise: float = ranged(0.2, NON_NEGATIVE)  #: target smoothing std, fraction of the action scale
    noise_clip: float = ranged(0.5, NON_NEGATIVE)  #: target smoothing clip, fraction of the action scale


#: TD3 (Fujimoto, van Hoof & Meger, 2018).
TD3 = register(
    AlgorithmSpec(name="td3", loss_class="cc_torchrl.objectives:TD3Loss", config=TD3LossConfig,
                  noise_keys=("policy_noise", "noise_clip")),
    store=False,
)
