"""The ``cc_*`` loss nodes of TorchRL's trainer config system and the factories they build with.

Each node subclasses TorchRL's ``LossConfig`` of the same algorithm, so it takes every field
of TorchRL's node with TorchRL's meaning *and TorchRL's default* (``loss_function="smooth_l1"``
for TD3 and SAC, ``delay_actor=False`` for DDPG): ``loss=td3`` and ``loss=cc_td3`` differ in
the implementation only. ``cc_sd3`` extends TD3's node with SD3's own fields.

The factories consume what TorchRL's own factories consume before the loss sees it: ``gamma``
(given to ``make_value_estimator``) and, for SAC, the fields of the discrete variant.

Importing this module imports TorchRL's config system (and fills Hydra's ``ConfigStore`` with
TorchRL's groups); Hydra's plugin scan skips it (the leading underscore), and the package's
config source imports it when an app loads one of the nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.trainers.algorithms.configs.objectives import DDPGLossConfig, SACLossConfig, TD3LossConfig

from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss

__all__ = [
    "CCDDPGLossConfig",
    "CCTD3LossConfig",
    "CCSACLossConfig",
    "CCSD3LossConfig",
    "NODES",
    "make_ddpg_loss",
    "make_td3_loss",
    "make_sac_loss",
    "make_sd3_loss",
]

_HERE = "hydra_plugins.cc_torchrl_trainers._losses"
#: The fields of TorchRL's ``SACLossConfig`` that only its discrete variant reads (its factory drops them otherwise).
DISCRETE_SAC_FIELDS = ("action_space", "num_actions", "target_entropy_weight")


def _with_gamma(loss, gamma):
    # TorchRL's factories: a ``gamma`` field sets the value estimator's discount
    if gamma is not None:
        loss.make_value_estimator(gamma=gamma)
    return loss


def make_ddpg_loss(*args, gamma: float | None = None, **kwargs) -> DDPGLoss:
    """:class:`~cc_torchrl.objectives.DDPGLoss` from the fields of TorchRL's ``DDPGLossConfig``."""
    return _with_gamma(DDPGLoss(*args, **kwargs), gamma)


def make_td3_loss(*args, gamma: float | None = None, **kwargs) -> TD3Loss:
    """:class:`~cc_torchrl.objectives.TD3Loss` from the fields of TorchRL's ``TD3LossConfig``."""
    return _with_gamma(TD3Loss(*args, **kwargs), gamma)


def make_sac_loss(*args, discrete: bool = False, gamma: float | None = None, **kwargs) -> SACLoss:
    """:class:`~cc_torchrl.objectives.SACLoss` from the fields of TorchRL's ``SACLossConfig``.

    ``discrete=True`` (TorchRL's ``DiscreteSACLoss``) is refused; the discrete variant's own
    fields are dropped otherwise, as TorchRL's factory drops them.
    """
    if discrete:
        raise ValueError(
            "loss=cc_sac: discrete=True is not supported; expected discrete=false (cc_torchrl's SACLoss is "
            "continuous SAC; TorchRL's loss=sac builds its DiscreteSACLoss for discrete actions)."
        )
    for name in DISCRETE_SAC_FIELDS:
        kwargs.pop(name, None)
    return _with_gamma(SACLoss(*args, **kwargs), gamma)


def make_sd3_loss(*args, gamma: float | None = None, num_qvalue_nets: int = 2, **kwargs) -> SD3Loss:
    """:class:`~cc_torchrl.objectives.SD3Loss` from the fields of TorchRL's ``TD3LossConfig`` and SD3's own.

    ``num_qvalue_nets`` must be 2 (SD3's two actor-critic pairs). TorchRL's ``TD3Trainer``
    acts with, and sends to the collector, the parameters of ``loss.actor_network``; SD3 trains
    two actors stacked in ``actor_network_params``, so ``loss.actor_network`` is given views of
    the first actor's trained parameters: the collector acts with :math:`\\pi_1` as it learns.
    """
    if num_qvalue_nets != SD3Loss.NUM_PAIRS:
        raise ValueError(
            f"loss=cc_sd3: num_qvalue_nets={num_qvalue_nets!r} is not supported; expected {SD3Loss.NUM_PAIRS} "
            "(SD3 trains two actor-critic pairs)."
        )
    loss = _with_gamma(SD3Loss(*args, **kwargs), gamma)
    # views of the stacked tensors the optimizer moves (``.data``: the module is not trained through them)
    loss.actor_network_params.data[0].to_module(loss.actor_network)
    return loss


@dataclass
class CCDDPGLossConfig(DDPGLossConfig):
    """TorchRL's ``DDPGLossConfig`` (every field, default and meaning), building :class:`~cc_torchrl.objectives.DDPGLoss`."""

    _target_: str = f"{_HERE}.make_ddpg_loss"


@dataclass
class CCTD3LossConfig(TD3LossConfig):
    """TorchRL's ``TD3LossConfig`` (every field, default and meaning), building :class:`~cc_torchrl.objectives.TD3Loss`."""

    _target_: str = f"{_HERE}.make_td3_loss"


@dataclass
class CCSACLossConfig(SACLossConfig):
    """TorchRL's ``SACLossConfig`` (every field, default and meaning), building :class:`~cc_torchrl.objectives.SACLoss`."""

    _target_: str = f"{_HERE}.make_sac_loss"


@dataclass
class CCSD3LossConfig(TD3LossConfig):
    """TorchRL's ``TD3LossConfig`` and SD3's own fields, building :class:`~cc_torchrl.objectives.SD3Loss`.

    Attributes:
        num_samples: ``K``, candidate actions per target.
        beta: the softmax's inverse temperature; the paper's per task is in
            :data:`cc_torchrl.objectives.SD3_BETA` (HalfCheetah 0.005).
        importance_sampling: divide each softmax weight by the density of its noise.
    """

    num_samples: int = 50
    beta: float = 0.05
    importance_sampling: bool = False
    _target_: str = f"{_HERE}.make_sd3_loss"


#: The node of each ``loss=`` option.
NODES = {"cc_ddpg": CCDDPGLossConfig, "cc_td3": CCTD3LossConfig, "cc_sac": CCSACLossConfig, "cc_sd3": CCSD3LossConfig}
