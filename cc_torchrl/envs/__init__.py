"""Environment factory: a gymnasium task through TorchRL's ``GymWrapper`` and transforms.

``num_envs > 1`` copies of the task step as one batch, by one of four engines
(:data:`VECTORIZATION`): gymnasium's ``SyncVectorEnv`` or ``AsyncVectorEnv`` behind one TorchRL
:class:`~torchrl.envs.GymWrapper` (auto-reset off, so TorchRL resets the finished copies), or
TorchRL's own :class:`~torchrl.envs.SerialEnv` and :class:`~torchrl.envs.ParallelEnv` of
single-copy wrappers. MuJoCo's float64 observations are cast to float32 by gymnasium's
``TransformObservation`` on the numpy array, before TorchRL sees them: the cast TorchRL's
``DoubleToFloat`` would make on every step, at a fraction of its cost
(``benchmarks/env_step.py``); ``DoubleToFloat`` stays only for what the cast leaves.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import (
    DoubleToFloat,
    GymWrapper,
    InitTracker,
    ObservationNorm,
    ParallelEnv,
    RewardScaling,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)

from cc_torchrl._words import one_line

__all__ = [
    "EnvError", "VECTORIZATION", "env_spec", "check_env", "make_env", "observation_stats", "observation_dim",
    "action_scale",
]

#: how ``num_envs > 1`` copies of a task step together (``collector.vectorization``):
#: ``sync``/``async`` are gymnasium's vector envs in one :class:`~torchrl.envs.GymWrapper`,
#: ``serial``/``parallel`` TorchRL's :class:`~torchrl.envs.SerialEnv`/:class:`~torchrl.envs.ParallelEnv`.
VECTORIZATION = ("sync", "async", "serial", "parallel")


class EnvError(ValueError):
    """An environment that the pipeline cannot train on; the message names it and its space."""


def env_spec(name: str) -> gym.envs.registration.EnvSpec:
    """The gymnasium spec of ``name``; ``module:id`` first imports ``module`` (which registers ``id``).

    Raises:
        EnvError: gymnasium does not know the id (or the module does not import).

    Examples:
        >>> env_spec("Pendulum-v1").max_episode_steps
        200
        >>> env_spec("Pendulum-v0")
        Traceback (most recent call last):
        ...
        cc_torchrl.envs.EnvError: env.name='Pendulum-v0' is not a registered gymnasium environment (...); expected ...
    """
    module, _, env_id = name.rpartition(":")
    if module:
        try:
            _import_env_module(module)
        except ImportError as err:
            raise EnvError(
                f"env.name={name!r} is not a registered gymnasium environment ({one_line(err)}); expected a "
                "gymnasium id such as 'Pendulum-v1' or 'my_package.envs:MyEnv-v0'."
            ) from None
        except Exception as err:  # noqa: BLE001 - a relative name, or a module that raises on import
            raise EnvError(
                f"env.name={name!r} names module {module!r}, whose import failed ({type(err).__name__}: "
                f"{one_line(err)[:200]}); expected an importable module path such as 'my_package.envs'."
            ) from None
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as err:
        raise EnvError(
            f"env.name={name!r} is not a registered gymnasium environment ({one_line(err)}); expected a "
            "gymnasium id such as 'Pendulum-v1' or 'my_package.envs:MyEnv-v0'."
        ) from None
    if "mujoco" in str(spec.entry_point):  # before the model compiles: its warnings go through logging
        import mujoco  # noqa: F401

        from cc_torchrl.console import quiet_mujoco

        quiet_mujoco()
    return spec


def _import_env_module(module: str) -> None:
    """Import ``module`` of ``env.name=module:id``; a module that is not found is also looked for in the
    current directory, as ``python -m`` would (the ``cc-train`` script's own directory is first on its
    path, not the current one)."""
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as err:
        here = os.getcwd()
        top = module.split(".", 1)[0]
        if err.name != top or any(os.path.abspath(p or os.curdir) == here for p in sys.path):
            raise
        sys.path.append(here)  # after the installed packages: a local file shadows none of them
        importlib.import_module(module)


def _check_spaces(name: str, action_space: gym.Space, observation_space: gym.Space) -> None:
    box = gym.spaces.Box
    bounded = (
        isinstance(action_space, box)
        and np.issubdtype(action_space.dtype, np.floating)
        and bool(np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all())
        and bool((action_space.low < action_space.high).all())
    )
    if not bounded:
        raise EnvError(
            f"env.name={name!r} has action space {one_line(action_space)}; expected a bounded continuous "
            "gymnasium Box (float, finite low < high in every dimension)."
        )
    if len(action_space.shape) != 1:
        raise EnvError(
            f"env.name={name!r} has action space {one_line(action_space)}; expected a flat (one-dimensional) "
            "bounded continuous gymnasium Box."
        )
    if (not isinstance(observation_space, box) or len(observation_space.shape) != 1
            or not np.issubdtype(observation_space.dtype, np.floating)):
        raise EnvError(
            f"env.name={name!r} has observation space {one_line(observation_space)}; expected a flat float gymnasium "
            "Box (one float vector per step)."
        )


def check_env(name: str) -> None:
    """Check before any work that ``name`` exists and has a bounded continuous action space.

    Raises:
        EnvError: an unknown id, an environment that cannot be created, or an action space
            that is not a bounded continuous Box (the message names the space).

    Examples:
        >>> check_env("Pendulum-v1")
        >>> check_env("CartPole-v1")
        Traceback (most recent call last):
        ...
        cc_torchrl.envs.EnvError: env.name='CartPole-v1' has action space Discrete(2); expected a bounded ...
    """
    spec = env_spec(name)
    try:
        env = gym.make(spec, disable_env_checker=True)
    except Exception as err:  # noqa: BLE001 - any failure to build is the environment's, named with its cause
        raise EnvError(f"env.name={name!r} could not be created ({type(err).__name__}: {one_line(err)}).") from None
    try:
        _check_spaces(name, env.action_space, env.observation_space)
    finally:
        env.close()


def _check_action_space(name: str, env: GymWrapper) -> None:
    base = getattr(env, "_env", None)
    if base is not None:
        _check_spaces(name, base.action_space, base.observation_space)
    if "observation" not in env.observation_spec.keys():
        raise EnvError(
            f"env.name={name!r} has observations {list(env.observation_spec.keys())}; a single "
            "Box observation ('observation') is expected."
        )


def _one_copy(name: str, render_mode: str | None = None) -> gym.Env:
    """One copy of the task, built where it runs (an ``AsyncVectorEnv`` or ``ParallelEnv`` worker):
    as ``GymEnv`` builds its own, without gymnasium's checker and with MuJoCo's messages quieted,
    its float64 observations (MuJoCo's) cast to float32 by gymnasium's ``TransformObservation``."""
    # render_mode only when asked for: gymnasium passes it to the environment, which need not take it
    rendering = {} if render_mode is None else {"render_mode": render_mode}
    env = gym.make(env_spec(name), disable_env_checker=True, **rendering)
    space = env.observation_space
    if isinstance(space, gym.spaces.Box) and space.dtype == np.float64:
        # the cast TorchRL's DoubleToFloat makes, done on the numpy array before TorchRL sees it
        # (the bounds cast here, so that gymnasium does not warn of the precision they lose)
        space32 = gym.spaces.Box(space.low.astype(np.float32), space.high.astype(np.float32), space.shape, np.float32)
        env = gym.wrappers.TransformObservation(env, functools.partial(np.asarray, dtype=np.float32), space32)
    return env


def _wrapped_copy(name: str, device: str | torch.device | None, render_mode: str | None = None) -> GymWrapper:
    """One copy behind TorchRL's ``GymWrapper`` (a single env, or a ``SerialEnv``/``ParallelEnv`` copy)."""
    return GymWrapper(_one_copy(name, render_mode), device=device)


def _has_float64(env) -> bool:
    """Whether any of ``env``'s observation, action, reward or done entries is still float64."""
    specs = (env.full_observation_spec, env.full_action_spec, env.full_reward_spec, env.full_done_spec)
    return any(leaf.dtype == torch.float64 for spec in specs for leaf in spec.values(True, True))


def make_env(
    name: str,
    *,
    seed: int,
    device: str | torch.device | None = None,
    track_episode_starts: bool = True,
    normalize_observations: bool = False,
    normalization_frames: int = 1000,
    reward_scale: float = 1.0,
    max_episode_steps: int | None = None,
    observation_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
    num_envs: int = 1,
    vectorization: str = "sync",
    render_mode: str | None = None,
) -> TransformedEnv:
    """A seeded TorchRL env of the task with float32 observations and optional transforms.

    Args:
        name: a gymnasium id with a bounded continuous action space; ``module:id`` imports
            ``module`` first, so that a custom environment it registers can be named.

    Keyword Args:
        seed: environment seed (copy ``i`` of a gymnasium vector env is seeded ``seed + i``;
            TorchRL's serial and parallel envs derive each copy's seed from the one before).
        device: device of the environment's tensors; ``None`` (the default) leaves them where
            gymnasium's arrays become tensors, on the CPU, without TorchRL moving each step's
            entries to a device (a collector moves the batch where its ``device`` says).
        track_episode_starts: add an :class:`~torchrl.envs.InitTracker`, whose ``is_init``
            flag marks each episode's first step (what Ornstein-Uhlenbeck noise resets on;
            ``cc-train`` adds it only where its acting policy reads ``is_init``).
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
        num_envs: copies of the task stepped as one batch (batch size ``[num_envs]``).
        vectorization: how the copies step, one of :data:`VECTORIZATION`.
        render_mode: gymnasium's ``render_mode`` (``"rgb_array"`` for videos: see
            :mod:`cc_torchrl.video`); one copy only.

    Returns:
        The transformed environment.

    Examples:
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
        >>> make_env("Pendulum-v1", seed=0, num_envs=4).rollout(3)["next", "reward"].shape
        torch.Size([4, 3, 1])
    """
    env_spec(name)  # an unknown id fails here, with a hint, before gymnasium's own error
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r} is not supported; expected an integer >= 1.")
    if vectorization not in VECTORIZATION:
        raise ValueError(f"vectorization={vectorization!r} is not supported; expected one of {list(VECTORIZATION)}.")
    if render_mode is not None and num_envs != 1:
        raise ValueError(f"render_mode={render_mode!r} with num_envs={num_envs} is not supported; expected num_envs=1.")
    if num_envs == 1:
        base = _wrapped_copy(name, device, render_mode)
        _check_action_space(name, base)
    elif vectorization in ("sync", "async"):
        # auto-reset off: TorchRL resets the finished copies itself (gymnasium's reset_mask)
        vector_class = gym.vector.SyncVectorEnv if vectorization == "sync" else gym.vector.AsyncVectorEnv
        vector = vector_class([functools.partial(_one_copy, name)] * num_envs,
                              autoreset_mode=gym.vector.AutoresetMode.DISABLED)
        base = GymWrapper(vector, device=device)
    else:
        batched = SerialEnv if vectorization == "serial" else ParallelEnv
        base = batched(num_envs, functools.partial(_wrapped_copy, name, device))
    env = TransformedEnv(base)
    if track_episode_starts:
        env.append_transform(InitTracker())
    if _has_float64(base):  # what the observation cast left (a custom task's float64 actions or rewards)
        env.append_transform(DoubleToFloat())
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
            steps = -(-normalization_frames // num_envs)  # ceil: at least normalization_frames in all
            dims = (0,) if num_envs == 1 else (0, 1)  # [time] or [copies, time]
            norm.init_stats(num_iter=steps, reduce_dim=dims, cat_dim=len(dims) - 1)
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
