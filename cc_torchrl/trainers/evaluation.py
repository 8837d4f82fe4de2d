"""Deterministic evaluation of a policy."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable

import torch
from torchrl.envs import ExplorationType, set_exploration_type

__all__ = ["evaluate", "run_episodes"]


@torch.no_grad()
def run_episodes(env, policy, episodes: int, max_steps: int = 1000, *,
                 around: Callable[[int], object] | None = None) -> list[tuple[float, int]]:
    """``(undiscounted return, steps)`` of ``episodes`` deterministic episodes, one after the other.

    ``around(i)``, where given, is a context manager entered around episode ``i`` (or ``None`` for none):
    an :class:`~cc_torchrl.video.EpisodeRecorder`'s ``recording`` films the episodes it wraps.

    Examples:
        >>> from cc_torchrl.envs import make_env
        >>> from tensordict.nn import TensorDictModule
        >>> env = make_env("Pendulum-v1", seed=0, max_episode_steps=7)
        >>> policy = TensorDictModule(lambda obs: obs[..., :1] * 0, ["observation"], ["action"])
        >>> [steps for _, steps in run_episodes(env, policy, episodes=2)]
        [7, 7]
    """
    out = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for episode in range(episodes):
            manager = around(episode) if around is not None else None
            with manager if manager is not None else contextlib.nullcontext():
                rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            out.append((float(rollout["next", "reward"].sum()), int(rollout.shape[-1])))
    return out


def evaluate(env, policy, episodes: int, max_steps: int = 1000,
             around: Callable[[int], object] | None = None) -> list[float]:
    """Undiscounted returns of ``episodes`` deterministic episodes (:func:`~cc_torchrl.trainers.evaluation.run_episodes`'s).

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
    return [ret for ret, _ in run_episodes(env, policy, episodes, max_steps, around=around)]


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation; NaN for an empty list."""
    if not values:
        return math.nan, math.nan
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
