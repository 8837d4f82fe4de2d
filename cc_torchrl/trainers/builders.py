"""Turn a composed config into the loss, the acting policy, the optimizers and the updaters.

Each config group maps onto one builder here; the builders are public so that a hand-written
loop can assemble the same parts.
"""

from __future__ import annotations

import functools
import inspect
import logging
from collections.abc import Mapping

import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule
from torchrl.objectives import HardUpdate
from torchrl.objectives.utils import TargetNetUpdater

from cc_torchrl.envs import action_scale, observation_dim
from cc_torchrl.modules import make_deterministic_actor, make_qvalue, make_tanh_normal_actor
from cc_torchrl.objectives import (
    DDPGLoss,
    ForeachSoftUpdate,
    PairSoftUpdate,
    SACLoss,
    SD3Loss,
    SD3Policy,
    TD3Loss,
    sd3_beta,
)
from cc_torchrl.objectives.common import ActorCriticLoss

__all__ = [
    "LOSSES",
    "PIPELINE_LOSS_KEYS",
    "NOISE_KEYS",
    "build_loss",
    "build_policy",
    "build_optimizers",
    "build_target_updater",
]

log = logging.getLogger(__name__)

#: ``loss.name`` -> the loss class it builds.
LOSSES: dict[str, type[ActorCriticLoss]] = {"ddpg": DDPGLoss, "td3": TD3Loss, "sac": SACLoss, "sd3": SD3Loss}
#: Keys of the ``loss`` group that configure the pipeline, not the loss constructor.
PIPELINE_LOSS_KEYS = frozenset(
    {"name", "gamma", "policy_delay", "exploration_noise", "sequential", "exploration", "ou_theta", "ou_sigma"}
)
#: Constructor keys given in fractions of the action scale, converted to action units.
NOISE_KEYS = ("policy_noise", "noise_clip")
DEFAULT_SD3_BETA = 0.05


def _as_dict(cfg) -> dict:
    if isinstance(cfg, Mapping):
        return dict(cfg)
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def build_loss(loss_cfg, network_cfg, env, *, env_name: str | None = None) -> ActorCriticLoss:
    """The loss named by ``loss_cfg.name``, with fresh networks sized for ``env``.

    Every key of ``loss_cfg`` that is not a pipeline key is passed to the loss constructor
    under its own name (a key the constructor does not take raises ``TypeError``);
    ``policy_noise`` and ``noise_clip`` are converted from fractions of the action scale to
    action units, per dimension; ``gamma`` goes to ``make_value_estimator``.
    """
    cfg = _as_dict(loss_cfg)
    net = _as_dict(network_cfg)
    name = cfg["name"]
    if name not in LOSSES:
        raise ValueError(f"loss.name={name!r} is not supported; expected one of {sorted(LOSSES)}.")
    spec = env.action_spec
    obs_dim, act_dim = observation_dim(env), spec.shape[-1]
    hidden = {"hidden_sizes": list(net["hidden_sizes"]), "activation": net["activation"]}
    make_actor = make_tanh_normal_actor if name == "sac" else make_deterministic_actor
    actor = make_actor(obs_dim, spec, **hidden)
    critic = make_qvalue(obs_dim, act_dim, **hidden)

    kwargs = {k: v for k, v in cfg.items() if k not in PIPELINE_LOSS_KEYS}
    scale = action_scale(env)
    for key in NOISE_KEYS:
        if key in kwargs:
            kwargs[key] = float(kwargs[key]) * scale
    if name == "sd3" and kwargs.get("beta") is None:
        try:
            kwargs["beta"] = sd3_beta(env_name or "")
        except KeyError:
            kwargs["beta"] = DEFAULT_SD3_BETA
            log.info("loss.beta: %s is not in the SD3 table; using beta=%s", env_name, DEFAULT_SD3_BETA)
    if "action_spec" in inspect.signature(LOSSES[name]).parameters:
        kwargs["action_spec"] = spec
    loss = LOSSES[name](actor, critic, **kwargs)
    loss.make_value_estimator(gamma=cfg["gamma"])
    return loss


def build_policy(loss: ActorCriticLoss, loss_cfg, env) -> TensorDictModuleBase:
    """The acting policy: the actor (SD3: its Q rule) plus the configured exploration noise.

    The noise acts only under ``ExplorationType.RANDOM`` (the collector's mode); evaluation
    runs the same policy under ``ExplorationType.DETERMINISTIC``. SAC explores by sampling its
    own distribution and gets no extra noise.
    """
    cfg = _as_dict(loss_cfg)
    spec = env.action_spec
    scale = action_scale(env)
    if isinstance(loss, SACLoss):
        return loss.actor_network
    actor = SD3Policy(loss) if isinstance(loss, SD3Loss) else loss.actor_network
    if cfg.get("exploration", "gaussian") == "ou":
        if not torch.allclose(scale, scale[0]):
            raise ValueError(
                "loss.exploration='ou' needs the same action scale in every dimension (got "
                f"{scale.tolist()}); use loss.exploration=gaussian, whose noise is per dimension."
            )
        noise = OrnsteinUhlenbeckProcessModule(
            spec, theta=cfg["ou_theta"], sigma=cfg["ou_sigma"] * float(scale[0]), eps_init=1.0, eps_end=1.0
        )
    else:
        sigma = float(cfg["exploration_noise"])
        noise = AdditiveGaussianModule(spec, sigma_init=sigma, sigma_end=sigma, std=1.0)
        noise.std = scale.clone()  # per-dimension standard deviation: sigma * scale
    return TensorDictSequential(actor, noise)


def _named(loss: ActorCriticLoss, prefix: str) -> list[nn.Parameter]:
    return [p for n, p in loss.named_parameters() if n.startswith(prefix)]


def build_optimizers(loss: ActorCriticLoss, optim_cfg) -> dict[str, torch.optim.Optimizer]:
    """Adam for the actor, the critics and (SAC, learned) the temperature.

    ``optim.actor_lr`` / ``critic_lr`` / ``alpha_lr`` override ``optim.lr``; the critic gets
    ``optim.critic_weight_decay``.
    """
    cfg = _as_dict(optim_cfg)
    lr = cfg["lr"]
    # the fused kernel updates every tensor of a network in one call (CPU and CUDA); the
    # per-tensor loop it replaces took a fifth of a CPU update
    adam = functools.partial(torch.optim.Adam, fused=True)
    optimizers = {
        "actor": adam(_named(loss, "actor_network_params."), lr=cfg["actor_lr"] or lr),
        "critic": adam(
            _named(loss, f"{loss.critic_name}_params."),
            lr=cfg["critic_lr"] or lr,
            weight_decay=cfg["critic_weight_decay"],
        ),
    }
    if isinstance(loss, SACLoss) and not loss.fixed_alpha:
        optimizers["alpha"] = adam([loss.log_alpha], lr=cfg["alpha_lr"] or lr)
    return optimizers


def build_target_updater(loss: ActorCriticLoss, updater_cfg) -> TargetNetUpdater:
    """A soft update (``tau``; TorchRL's :class:`~torchrl.objectives.SoftUpdate` in one fused
    step, :class:`~cc_torchrl.objectives.ForeachSoftUpdate`) or TorchRL's
    :class:`~torchrl.objectives.HardUpdate` (``interval``); for SD3 the soft updater can move
    one pair at a time (:class:`~cc_torchrl.objectives.PairSoftUpdate`)."""
    cfg = _as_dict(updater_cfg)
    if cfg["name"] == "soft":
        tau = cfg["tau"]
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"target_updater.tau={tau!r} is not supported; expected 0 < tau <= 1.")
        return (PairSoftUpdate if isinstance(loss, SD3Loss) else ForeachSoftUpdate)(loss, tau=tau)
    if cfg["name"] == "hard":
        interval = cfg["interval"]
        if isinstance(interval, bool) or not isinstance(interval, int) or interval < 1:
            raise ValueError(f"target_updater.interval={interval!r} is not supported; expected an integer >= 1.")
        return HardUpdate(loss, value_network_update_interval=interval)
    raise ValueError(f"target_updater.name={cfg['name']!r} is not supported; expected 'soft' or 'hard'.")
