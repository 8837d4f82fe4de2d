"""SAC for the pipeline: a tanh-normal actor that explores by sampling, and a learned temperature."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from cc_torchrl.algorithms import register
from cc_torchrl.algorithms.spec import AlgorithmSpec, named_parameters
from cc_torchrl.configs.ranges import COUNT, ENTROPY, POSITIVE, Range, ranged
from cc_torchrl.configs.loss import LossConfig

__all__ = ["SACLossConfig", "SAC"]


@dataclass
class SACLossConfig(LossConfig):
    name: str = "sac"
    num_qvalue_nets: int = ranged(2, COUNT)  #: critics in the ensemble
    alpha_init: float = ranged(1.0, POSITIVE)  #: initial temperature, > 0
    min_alpha: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: lower temperature clamp
    max_alpha: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: upper temperature clamp
    fixed_alpha: bool = False  #: keep the temperature at alpha_init
    target_entropy: Any = ranged("auto", ENTROPY)  #: "auto" (-dim(A)) or a number


def _acting(loss, cfg, env):
    from cc_torchrl.modules import TanhNormalSampler

    # explores by sampling its own distribution: the actor's tanh-normal, drawn without
    # building a distribution object per step (the same draws, the same live parameters)
    return TanhNormalSampler.from_actor(loss.actor_network)


def _groups(loss) -> dict:
    groups = {
        "actor": named_parameters(loss, "actor_network_params."),
        "critic": named_parameters(loss, "qvalue_network_params."),
    }
    if not loss.fixed_alpha:
        groups["alpha"] = [loss.log_alpha]
    return groups


def _temperature(loss, actor_metadata: dict, batch, optimizers) -> tuple[list, dict]:
    """The temperature's loss, optimized with the actor's (they share no parameter: one backward)."""
    loss_alpha, metrics = loss.alpha_loss(actor_metadata["log_prob"], batch)
    terms = [("alpha", loss_alpha, "loss_alpha")] if "alpha" in optimizers else []
    return terms, {**metrics, "loss_alpha": loss_alpha.detach()}


def _rules(cfg) -> list[tuple[bool, str]]:
    low, high, init = cfg.loss.min_alpha, cfg.loss.max_alpha, cfg.loss.alpha_init
    return [
        (
            low is not None and high is not None and low > high,
            f"loss.min_alpha={low} is above loss.max_alpha={high}; expected min_alpha <= max_alpha",
        ),
        (
            (low is not None and init < low) or (high is not None and init > high),
            f"loss.alpha_init={init} is outside [loss.min_alpha, loss.max_alpha] = "
            f"[{'null' if low is None else low}, {'null' if high is None else high}]; "
            "expected an initial temperature inside the clamp",
        ),
    ]


def max_entropy(env) -> float:
    """The largest differential entropy an action distribution on the env's action box can have,
    in nats: the uniform distribution's, ``sum(log(high - low))``. A tanh-squashed Gaussian stays
    below it, so a ``target_entropy`` at or above it can never be met."""
    from cc_torchrl.envs import action_scale

    scale = action_scale(env)
    return float((2 * scale.reshape(-1, scale.shape[-1])[0]).log().sum())  # one copy's, of a batched env


def _env_rules(cfg, env) -> list[tuple[bool, str]]:
    target = cfg.loss.target_entropy
    if target == "auto":
        return []
    bound = max_entropy(env)
    return [(
        target >= bound,
        f"loss.target_entropy={target} is at or above {bound:.3g} nats, the most that an action in the box of "
        f"{cfg.env.name} can have (the uniform distribution's, sum(log(high - low)) over its "
        f"{env.action_spec.shape[-1]} dimensions); the temperature would grow without end; "
        f"expected a number below {bound:.3g}, or 'auto' (-dim(A))",
    )]


def _health(loss, cfg) -> dict:
    learned = not loss.fixed_alpha
    return {
        "target_entropy": float(loss.target_entropy),
        "alpha_bounds": (cfg.loss.min_alpha, cfg.loss.max_alpha) if learned else None,
    }


#: SAC (Haarnoja et al., 2018), the v2 loss with twin critics and automatic temperature.
SAC = register(
    AlgorithmSpec(
        name="sac",
        loss_class="cc_torchrl.objectives:SACLoss",
        config=SACLossConfig,
        make_actor="cc_torchrl.modules:make_tanh_normal_actor",
        acting_policy=_acting,
        parameter_groups=_groups,
        actor_terms=_temperature,
        rules=_rules,
        env_rules=_env_rules,
        health=_health,
    ),
    store=False,
)
