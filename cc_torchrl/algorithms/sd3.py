"""SD3 for the pipeline: two pairs, the softmax target, the Q rule for acting, the paper's beta table."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

from cc_torchrl.algorithms import register
from cc_torchrl.algorithms.spec import AlgorithmSpec, noisy_policy
from cc_torchrl.configs.loss import LossConfig
from cc_torchrl.configs.ranges import COUNT, NON_NEGATIVE, Range, ranged

__all__ = ["SD3LossConfig", "SD3"]

log = logging.getLogger("cc_torchrl")

#: ``beta`` for tasks outside the paper's table (Hopper's).
DEFAULT_SD3_BETA = 0.05


@dataclass
class SD3LossConfig(LossConfig):
    name: str = "sd3"
    num_samples: int = ranged(50, COUNT)  #: K, candidate actions per target
    #: softmax inverse temperature; null: the paper's per-task table
    beta: Optional[float] = ranged(None, Range(0, optional=True))
    policy_noise: float = ranged(0.2, NON_NEGATIVE)  #: candidate noise std, fraction of the action scale
    noise_clip: float = ranged(0.5, NON_NEGATIVE)  #: candidate noise clip, fraction of the action scale
    importance_sampling: bool = False  #: divide the softmax weights by the noise density
    sequential: bool = False  #: the paper's schedule: pair 1 on one batch, then pair 2 on another


def _acting(loss, cfg, env):
    from cc_torchrl.objectives import SD3Policy

    return noisy_policy(SD3Policy(loss), cfg, env)


def _beta(kwargs: dict, env_name: str) -> dict:
    from cc_torchrl.objectives import sd3_beta

    if kwargs.get("beta") is None:
        try:
            kwargs["beta"] = sd3_beta(env_name or "")
        except KeyError:
            kwargs["beta"] = DEFAULT_SD3_BETA
            log.info("loss.beta: %s is not in the SD3 table; using beta=%s", env_name, DEFAULT_SD3_BETA)
    return kwargs


#: SD3 (Pan, Cai & Huang, 2020).
SD3 = register(
    AlgorithmSpec(
        name="sd3",
        loss_class="cc_torchrl.objectives:SD3Loss",
        config=SD3LossConfig,
        acting_policy=_acting,
        pairs=2,
        pipeline_keys=frozenset({"sequential"}),
        noise_keys=("policy_noise", "noise_clip"),
        prepare=_beta,
        target_updater="cc_torchrl.objectives:PairSoftUpdate",
    ),
    store=False,
)
