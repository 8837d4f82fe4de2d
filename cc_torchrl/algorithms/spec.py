"""What the pipeline needs to know about an algorithm, declared once, next to it.

An :class:`AlgorithmSpec` holds everything in which DDPG, TD3, SAC and SD3 differ for
``cc-train``: the loss class and its config schema, the actor to build, the acting policy,
the optimizers' parameter groups, the critic loss's name, the extra losses a step optimizes
(SAC's temperature), the update schedule (SD3's pairs) and the config rules that only hold
for it. The builders, :class:`~cc_torchrl.trainers.UpdateStep`, the loop and the validation
read the spec; none of them branches on the loss type.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the spec files import no torch, so that the config schemas beside them do not either
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictModuleBase
    from torch import nn

    from cc_torchrl.objectives.common import ActorCriticLoss

__all__ = ["AlgorithmSpec", "noisy_policy", "named_parameters"]

#: the fields that may be given as ``"module:attribute"``, imported on first use
IMPORTED_FIELDS = frozenset({"loss_class", "make_actor", "target_updater"})

def named_parameters(loss: ActorCriticLoss, prefix: str) -> list[nn.Parameter]:
    """The loss's trainable parameters whose name starts with ``prefix``."""
    return [p for n, p in loss.named_parameters() if n.startswith(prefix)]


def _default_groups(loss: ActorCriticLoss) -> dict[str, list[nn.Parameter]]:
    return {
        "actor": named_parameters(loss, "actor_network_params."),
        "critic": named_parameters(loss, f"{loss.critic_name}_params."),
    }


def noisy_policy(actor: TensorDictModuleBase, cfg: Mapping, env) -> TensorDictModuleBase:
    """``actor`` followed by the configured exploration noise (``loss.exploration``: Gaussian or OU).

    The noise scales are fractions of the action scale, converted here to action units per
    dimension; the noise acts only under ``ExplorationType.RANDOM`` (the collector's mode).
    Gaussian noise is :class:`~cc_torchrl.modules.GaussianExploration` (the draws of TorchRL's
    ``AdditiveGaussianModule``, without its spec checks on every step); OU noise is
    :class:`~cc_torchrl.modules.OrnsteinUhlenbeckExploration` (the process of TorchRL's
    ``OrnsteinUhlenbeckProcessModule`` with ``eps_init=eps_end=1``, its state under the same
    tensordict keys). OU's ``sigma`` is one number, ``ou_sigma`` times the first dimension's
    scale: validation requires the same scale in every dimension.
    """
    import torch
    from tensordict.nn import TensorDictSequential

    from cc_torchrl.envs import action_scale
    from cc_torchrl.modules import GaussianExploration, OrnsteinUhlenbeckExploration

    spec, scale = env.action_spec, action_scale(env)
    if cfg.get("exploration", "gaussian") == "ou":
        noise = OrnsteinUhlenbeckExploration(
            spec.space.low, spec.space.high, theta=cfg["ou_theta"], sigma=cfg["ou_sigma"] * float(scale[0])
        )
    else:
        # standard deviation sigma * scale per dimension; sigma as the float32 number TorchRL's module held
        sigma = torch.tensor(float(cfg["exploration_noise"]), dtype=torch.float32)
        noise = GaussianExploration(spec.space.low, spec.space.high, sigma, scale)
    return TensorDictSequential(actor, noise)


def _deterministic_acting(loss: ActorCriticLoss, cfg: Mapping, env) -> TensorDictModuleBase:
    return noisy_policy(loss.actor_network, cfg, env)


def _no_terms(loss, actor_metadata: dict, batch: TensorDictBase, optimizers: Mapping) -> tuple[list, dict]:
    return [], {}


def _no_rules(cfg) -> list[tuple[bool, str]]:
    return []


def _no_health(loss, cfg) -> dict:
    return {}


def _no_env_rules(cfg, env) -> list[tuple[bool, str]]:
    return []


def _unchanged(kwargs: dict, env_name: str) -> dict:
    return kwargs


@dataclass(frozen=True)
class AlgorithmSpec:
    """One algorithm, as the pipeline builds, steps and checks it.

    Args:
        name: the ``loss=`` option and ``loss.name`` value.
        loss_class: the loss module.
        config: the ``loss`` group's schema (a :class:`~cc_torchrl.configs.loss.LossConfig`
            subclass whose ``name`` defaults to ``name``).
        make_actor: ``(obs_dim, action_spec, hidden_sizes=, activation=) -> actor``.
        acting_policy: ``(loss, loss_cfg, env) -> policy`` the collector acts with (exploration
            included; evaluation runs it deterministically).
        parameter_groups: ``loss -> {optimizer name: parameters}``; ``actor`` and ``critic``
            always, others (SAC's ``alpha``) where the algorithm has them. An optimizer's
            learning rate is ``optim.<name>_lr``, else ``optim.lr``.
        critic_loss_key: the critic loss's name in the logs (TorchRL's: ``loss_value`` for DDPG).
        actor_terms: ``(loss, actor_metadata, batch, optimizers) -> (terms, metrics)``: the
            losses optimized together with the actor's (SAC's temperature), each with its
            optimizer, and the metrics they add.
        pairs: the number of actor-critic pairs the loss trains (SD3: 2); ``sequential``
            updates, pair by pair, need more than one.
        pipeline_keys: ``loss`` keys the pipeline reads and the constructor does not take.
        noise_keys: constructor keys given in fractions of the action scale.
        prepare: ``(constructor kwargs, env name) -> kwargs``: what the algorithm derives from
            the environment (SD3's per-task ``beta``).
        rules: ``cfg -> [(broken, message)]``: config rules that only hold for this algorithm.
        env_rules: ``(cfg, env) -> [(broken, message)]``: rules that need the environment.
        health: ``(loss, cfg) -> kwargs`` of :class:`~cc_torchrl.trainers.health.HealthMonitor`
            (SAC's entropy target and temperature bounds).
        target_updater: the soft target updater class.

    ``loss_class``, ``make_actor`` and ``target_updater`` may be given as ``"module:attribute"``
    (:data:`IMPORTED_FIELDS`), imported when first read: a spec file then imports no torch, and
    ``cc-train --help`` or a compose-time error answers without it.
    """

    name: str
    loss_class: type[ActorCriticLoss] | str
    config: type
    make_actor: Callable | str = "cc_torchrl.modules:make_deterministic_actor"
    acting_policy: Callable = _deterministic_acting
    parameter_groups: Callable[[ActorCriticLoss], dict] = _default_groups
    critic_loss_key: str = "loss_qvalue"
    actor_terms: Callable = _no_terms
    pairs: int = 1
    pipeline_keys: frozenset = field(default_factory=frozenset)
    noise_keys: tuple[str, ...] = ()
    prepare: Callable[[dict, str], dict] = _unchanged
    rules: Callable = _no_rules
    env_rules: Callable = _no_env_rules
    health: Callable = _no_health
    target_updater: type | str = "cc_torchrl.objectives:ForeachSoftUpdate"

    def __getattribute__(self, name: str):
        value = object.__getattribute__(self, name)
        if isinstance(value, str) and name in IMPORTED_FIELDS:  # "module:attribute": import it, once
            module, attribute = value.split(":")
            value = getattr(importlib.import_module(module), attribute)
            object.__setattr__(self, name, value)
        return value
