"""Environment factory: a gymnasium task through TorchRL's ``GymEnv`` and transforms."""

from __future__ import annotations

import gymnasium as gym
import torch
from torchrl.data.tensor_specs import Bounded
from torchrl.envs import (
    DoubleToFloat,
    GymEnv,
    InitTracker,
    ObservationNorm,
    RewardScaling,
    StepCounter,
    TransformedEnv,
)

__all__ = ["EnvError", "check_env_name", "make_env", "observation_stats", "observation_dim", "action_scale"]


class EnvError(ValueError):
    """An environment that the pipeline cannot train on."""


def check_env_name(name: str) -> None:
    """Fail early, with the id and a hint, for an id gymnasium does not know."""
    try:
        gym.spec(name)
    except gym.error.Error as err:
        raise EnvError(f"env.name={name!r} is not a registered gymnasium environment ({err}).") from None


def _check_action_space(name: str, env: GymEnv) -> None:
    spec = env.action_spec
    ok = (
        isinstance(spec, Bounded)
        and spec.dtype.is_floating_point
        and bool(torch.isfinite(spec.space.low).all() and torch.isfinite(spec.space.high).all())
    )
    if not ok:
        raise EnvError(
            f"env.name={name!r} has action space {spec!r}; cc_torchrl trains on a bounded "
            "continuous (gymnasium Box) action space only."
        )
    if "observation" not in env.observation_spec.keys():
        raise EnvError(
            f"env.name={name!r} has observations {list(env.observation_spec.keys())}; a single "
            "Box observation ('observation') is expected."
        )


def make_env(
    name: str,
    *,
    seed: int,
    device: str | torch.device = "cpu",
    normalize_observations: bool = False,
    normalization_frames: int = 1000,
    reward_scale: float = 1.0,
    max_episode_steps: int | None = None,
    observation_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> TransformedEnv:
    """A seeded ``GymEnv`` with float observations, an init tracker and optional transforms.

    Args:
        name: a gymnasium id with a bounded continuous action space.

    Keyword Args:
        seed: environment seed.
        device: device of the environment's tensors.
        normalize_observations: add an :class:`~torchrl.envs.ObservationNorm` whose statistics
            are estimated from ``normalization_frames`` random steps (or taken from
            ``observation_stats``).
        normalization_frames: random steps used to estimate the statistics.
        reward_scale: multiply every reward by this (:class:`~torchrl.envs.RewardScaling`).
        max_episode_steps: truncate episodes after this many steps
            (:class:`~torchrl.envs.StepCounter`); ``None`` keeps the environment's own limit.
        observation_stats: ``(loc, scale)`` to reuse instead of estimating them (the
            evaluation environment, the workers and a resumed run reuse the training one's);
            see :func:`observation_stats`.

    Returns:
        The transformed environment.

    Examples:
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """
    check_env_name(name)
    base = GymEnv(name, device=device)
    _check_action_space(name, base)
    env = TransformedEnv(base, DoubleToFloat())
    env.append_transform(InitTracker())
    if max_episode_steps is not None:
        env.append_transform(StepCounter(max_steps=max_episode_steps))
    if reward_scale != 1.0:
        env.append_transform(RewardScaling(loc=0.0, scale=reward_scale))
    if normalize_observations:
        norm = ObservationNorm(in_keys=["observation"], standard_normal=True)
        env.append_transform(norm)
        if observation_stats is not None:
            norm.loc, norm.scale = (t.clone() for t in observation_stats)
        else:
            env.set_seed(seed)
            norm.init_stats(num_iter=normalization_frames, reduce_dim=0, cat_dim=0)
            norm.scale.clamp_(min=1e-6)  # a constant observation must not divide by zero
    env.set_seed(seed)
    return env


def observation_stats(env: TransformedEnv) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``(loc, scale)`` of the environment's :class:`~torchrl.envs.ObservationNorm`, if any."""
    for transform in env.transform:
        if isinstance(transform, ObservationNorm):
            return transform.loc.detach().clone(), transform.scale.detach().clone()
    return None


def observation_dim(env) -> int:
    """Size of the (flat) observation."""
    return int(env.observation_spec["observation"].shape[-1])


def action_scale(env) -> torch.Tensor:
    """Half the range of each action dimension: the unit of the papers' noise scales."""
    spec = env.action_spec
    return (spec.space.high - spec.space.low) / 2
