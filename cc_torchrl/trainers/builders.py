"""Turn a composed config into the loss, the acting policy, the optimizers and the updaters.

Each config group maps onto one builder here; the builders are public so that a hand-written
loop can assemble the same parts.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Mapping

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import HardUpdate
from torchrl.objectives.utils import TargetNetUpdater

from cc_torchrl.algorithms import AlgorithmSpec, RegistryView, spec_named, spec_of
from cc_torchrl.envs import action_scale, observation_dim
from cc_torchrl.modules import make_qvalue
from cc_torchrl.objectives.common import ActorCriticLoss

__all__ = [
    "LOSSES",
    "PIPELINE_LOSS_KEYS",
    "build_loss",
    "build_policy",
    "build_optimizers",
    "build_target_updater",
]



#: ``loss.name`` -> the loss class it builds.
LOSSES: Mapping[str, type[ActorCriticLoss]] = RegistryView("loss_class")
#: Keys of every ``loss`` group that configure the pipeline, not the loss constructor (an
#: algorithm adds its own: ``AlgorithmSpec.pipeline_keys``).
PIPELINE_LOSS_KEYS = frozenset({"name", "gamma", "policy_delay", "exploration_noise", "n_step"})


def _as_dict(cfg) -> dict:
    if isinstance(cfg, Mapping):
        return dict(cfg)
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def build_loss(loss_cfg, network_cfg, env, *, env_name: str | None = None) -> ActorCriticLoss:
    """The loss of the algorithm ``loss_cfg.name``, with fresh networks sized for ``env``.

    Every key of ``loss_cfg`` that is not a pipeline key is passed to the loss constructor
    under its own name (a key the constructor does not take raises ``TypeError``); the
    algorithm's noise keys are converted from fractions of the action scale to action units,
    per dimension; ``gamma`` goes to ``make_value_estimator``.
    """
    cfg = _as_dict(loss_cfg)
    net = _as_dict(network_cfg)
    algorithm = spec_named(cfg["name"])
    action_spec = env.action_spec
    obs_dim, act_dim = observation_dim(env), action_spec.shape[-1]
    hidden = {"hidden_sizes": list(net["hidden_sizes"]), "activation": net["activation"]}
    actor = algorithm.make_actor(obs_dim, action_spec, **hidden)
    critic = make_qvalue(obs_dim, act_dim, **hidden)

    kwargs = {k: v for k, v in cfg.items() if k not in PIPELINE_LOSS_KEYS | algorithm.pipeline_keys}
    scale = action_scale(env)
    for key in algorithm.noise_keys:
        if key in kwargs:
            kwargs[key] = float(kwargs[key]) * scale
    kwargs = algorithm.prepare(kwargs, env_name or "")
    if "action_spec" in inspect.signature(algorithm.loss_class).parameters:
        kwargs["action_spec"] = action_spec
    loss = algorithm.loss_class(actor, critic, **kwargs)
    loss.make_value_estimator(gamma=cfg["gamma"])
    return loss


def build_policy(loss: ActorCriticLoss, loss_cfg, env, *,
                 algorithm: AlgorithmSpec | None = None) -> TensorDictModuleBase:
    """The acting policy the algorithm declares: the actor (SD3: its Q rule) plus exploration noise.

    The noise acts only under ``ExplorationType.RANDOM`` (the collector's mode); evaluation
    runs the same policy under ``ExplorationType.DETERMINISTIC``. SAC explores by sampling its
    own distribution and gets no extra noise. ``algorithm``: its spec (by default the
    registered one of the loss's class).
    """
    return (algorithm or spec_of(loss)).acting_policy(loss, _as_dict(loss_cfg), env)


def build_optimizers(
    loss: ActorCriticLoss, optim_cfg, *, algorithm: AlgorithmSpec | None = None
) -> dict[str, torch.optim.Optimizer]:
    """Adam for each parameter group the algorithm declares (actor, critics, SAC's temperature).

    ``optim.<group>_lr`` (``actor_lr``, ``critic_lr``, ``alpha_lr``) overrides ``optim.lr``; the
    critic gets ``optim.critic_weight_decay``.
    """
    cfg = _as_dict(optim_cfg)
    lr = cfg["lr"]
    # the fused kernel updates every tensor of a network in one call (CPU and CUDA); the
    # per-tensor loop it replaces took a fifth of a CPU update
    adam = functools.partial(torch.optim.Adam, fused=True)
    optimizers = {}
    for name, params in (algorithm or spec_of(loss)).parameter_groups(loss).items():
        decay = cfg["critic_weight_decay"] if name == "critic" else 0.0
        optimizers[name] = adam(params, lr=cfg.get(f"{name}_lr") or lr, weight_decay=decay)
    return optimizers


def build_target_updater(loss: ActorCriticLoss, updater_cfg, *,
                         algorithm: AlgorithmSpec | None = None) -> TargetNetUpdater:
    """A soft update (``tau``; the algorithm's soft updater: TorchRL's
    :class:`~torchrl.objectives.SoftUpdate` in one fused step,
    :class:`~cc_torchrl.objectives.ForeachSoftUpdate`, or SD3's pair by pair,
    :class:`~cc_torchrl.objectives.PairSoftUpdate`) or TorchRL's
    :class:`~torchrl.objectives.HardUpdate` (``interval``). The ranges are the schema's."""
    cfg = _as_dict(updater_cfg)
    if cfg["name"] == "soft":
        return (algorithm or spec_of(loss)).target_updater(loss, tau=cfg["tau"])
    return HardUpdate(loss, value_network_update_interval=cfg["interval"])
