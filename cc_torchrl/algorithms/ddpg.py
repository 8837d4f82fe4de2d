"""DDPG for the pipeline: the paper's target actor, Gaussian or Ornstein-Uhlenbeck exploration."""

from __future__ import annotations

from dataclasses import dataclass

from cc_torchrl.algorithms import register
from cc_torchrl.algorithms.spec import AlgorithmSpec
from cc_torchrl.configs.loss import LossConfig
from cc_torchrl.configs.ranges import NON_NEGATIVE, OneOf, ranged

__all__ = ["DDPGLossConfig", "DDPG"]


@dataclass
class DDPGLossConfig(LossConfig):
    name: str = "ddpg"
    delay_actor: bool = True  #: keep a target actor (the paper's DDPG)
    delay_value: bool = True  #: keep a target critic
    exploration: str = ranged("gaussian", OneOf(("gaussian", "ou")))  #: gaussian | ou
    ou_theta: float = ranged(0.15, NON_NEGATIVE)  #: OU mean reversion (exploration=ou)
    ou_sigma: float = ranged(0.2, NON_NEGATIVE)  #: OU noise scale, fraction of the action scale (exploration=ou)


def _env_rules(cfg, env) -> list[tuple[bool, str]]:
    import torch

    from cc_torchrl.envs import action_scale

    scale = action_scale(env)
    return [(
        cfg.loss.get("exploration") == "ou" and not torch.allclose(scale, scale[0]),
        f"loss.exploration='ou' needs the same action scale in every dimension (got {scale.tolist()}); "
        "expected loss.exploration=gaussian, whose noise is per dimension",
    )]


#: DDPG (Lillicrap et al., 2016); TorchRL names its critic loss ``loss_value``.
DDPG = register(
    AlgorithmSpec(
        name="ddpg",
        loss_class="cc_torchrl.objectives:DDPGLoss",
        config=DDPGLossConfig,
        critic_loss_key="loss_value",
        pipeline_keys=frozenset({"exploration", "ou_theta", "ou_sigma"}),
        env_rules=_env_rules,
    ),
    store=False,
)
