"""Deterministic evaluation of a policy."""

from __future__ import annotations

import math

import torch
from torchrl.envs import ExplorationType, set_exploration_type

__all__ = ["evaluate"]


@torch.no_grad()
def evaluate(env, policy, episodes: int, max_steps: int = 1000) -> list[float]:
    """Undiscounted returns of ``episodes`` deterministic episodes.

    The policy runs under ``ExplorationType.DETERMINISTIC``: exploration noise is off and SAC
    acts with the tanh of its mean.

    Examples:
        >>> from cc_torchrl.envs import make_env
        >>> from tensordict.nn import TensorDictModule
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> policy = TensorDictModule(lambda obs: obs[..., :1] * 0, ["observation"], ["action"])
        >>> returns = evaluate(env, policy, episodes=2, max_steps=10)
        >>> len(returns)
        2
    """
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(rollout["next", "reward"].sum()))
    return returns


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation; NaN for an empty list."""
    if not values:
        return math.nan, math.nan
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
