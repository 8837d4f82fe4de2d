"""Tiny gymnasium environments for the reliability tests, registered when this module is imported.

Name them as ``tests.reliability.envs:<id>`` (``env.name``), so that a ``cc-train`` subprocess
imports this module, and with it the registration, before it makes the environment.
"""

import multiprocessing
import os

import gymnasium as gym
import numpy as np

__all__ = ["NaNRewardEnv", "UnboundedActionEnv", "NaNObservationEnv", "IntObservationEnv", "ImageObservationEnv",
           "MatrixActionEnv", "CrashingEnv", "NAN_REWARD", "UNBOUNDED_ACTION", "NAN_OBSERVATION", "INT_OBSERVATION",
           "IMAGE_OBSERVATION", "MATRIX_ACTION", "STEP_RAISES", "RESET_RAISES",
           "ExitsInWorkerEnv", "EXITS_IN_WORKER"]

NAN_REWARD = "CCNaNReward-v0"
UNBOUNDED_ACTION = "CCUnboundedAction-v0"
NAN_OBSERVATION = "CCNaNObservation-v0"
INT_OBSERVATION = "CCIntObservation-v0"
IMAGE_OBSERVATION = "CCImageObservation-v0"
MATRIX_ACTION = "CCMatrixAction-v0"
STEP_RAISES = "CCStepRaises-v0"
RESET_RAISES = "CCResetRaises-v0"
EXITS_IN_WORKER = "CCExitsInWorker-v0"


class NaNRewardEnv(gym.Env):
    """A point on a line, reward ``-|x|``; from its ``nan_after``-th step on (over all episodes), a NaN reward.

    ``CC_TEST_NAN_AFTER`` in the environment overrides ``nan_after`` (the environment "fixed", for a resume)."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, nan_after: int = 220, **kwargs) -> None:  # GymEnv passes frameskip
        self.nan_after = int(os.environ.get("CC_TEST_NAN_AFTER", nan_after))
        self.steps, self.x = 0, 0.0

    def _obs(self):
        return np.array([self.x, 1.0], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        return self._obs(), {}

    def step(self, action):
        self.steps += 1
        self.x = float(np.clip(self.x + 0.1 * float(action[0]), -10, 10))
        reward = float("nan") if self.steps >= self.nan_after else -abs(self.x)
        return self._obs(), reward, False, False, {}


class UnboundedActionEnv(NaNRewardEnv):
    """The same point, driven by an unbounded continuous action: not a bounded Box."""

    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)


class NaNObservationEnv(NaNRewardEnv):
    """The same point, whose observation turns NaN from its ``nan_after``-th step on (rewards stay finite)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if self.steps >= self.nan_after:
            obs = np.array([np.nan, 1.0], dtype=np.float32)
        return obs, -abs(self.x), terminated, truncated, info


class IntObservationEnv(NaNRewardEnv):
    """Integer observations (a grid position): not a float Box."""

    observation_space = gym.spaces.Box(-10, 10, (2,), np.int64)

    def _obs(self):
        return np.array([round(self.x), 1], dtype=np.int64)


class ImageObservationEnv(NaNRewardEnv):
    """A 2x2 observation: not a flat vector."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (2, 2), np.float32)

    def _obs(self):
        return np.full((2, 2), self.x, dtype=np.float32)


class MatrixActionEnv(NaNRewardEnv):
    """A 2x2 action array: not a flat vector."""

    action_space = gym.spaces.Box(-1.0, 1.0, (2, 2), np.float32)

    def step(self, action):
        return super().step(np.asarray(action).reshape(-1))


class CrashingEnv(NaNRewardEnv):
    """Raises ``RuntimeError`` in ``step()`` from its ``crash_step``-th step, or in ``reset()`` from its
    ``crash_reset``-th reset (over all episodes); finite otherwise."""

    def __init__(self, crash_step: int | None = None, crash_reset: int | None = None, **kwargs) -> None:
        super().__init__(nan_after=10**9)
        self.crash_step, self.crash_reset, self.resets = crash_step, crash_reset, 0

    def reset(self, *, seed=None, options=None):
        self.resets += 1
        if self.crash_reset is not None and self.resets >= self.crash_reset:
            raise RuntimeError(f"simulator lost at reset {self.resets}")
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if self.crash_step is not None and self.steps + 1 >= self.crash_step:
            raise RuntimeError(f"simulator lost at step {self.steps + 1}")
        return super().step(action)


class ExitsInWorkerEnv(NaNRewardEnv):
    """The point of :class:`NaNRewardEnv` (finite), whose making ends a collector's worker process with status 1: a
    worker that dies while the collector starts, before it reports ready. The main process makes it as usual."""

    def __init__(self, **kwargs) -> None:
        if multiprocessing.parent_process() is not None:
            os._exit(1)
        super().__init__(nan_after=10**9)


gym.register(NAN_OBSERVATION, entry_point=NaNObservationEnv, max_episode_steps=50)
gym.register(INT_OBSERVATION, entry_point=IntObservationEnv, max_episode_steps=50)
gym.register(IMAGE_OBSERVATION, entry_point=ImageObservationEnv, max_episode_steps=50)
gym.register(MATRIX_ACTION, entry_point=MatrixActionEnv, max_episode_steps=50)
gym.register(STEP_RAISES, entry_point=CrashingEnv, max_episode_steps=50, kwargs={"crash_step": 230})
gym.register(RESET_RAISES, entry_point=CrashingEnv, max_episode_steps=50, kwargs={"crash_reset": 8})
gym.register(NAN_REWARD, entry_point=NaNRewardEnv, max_episode_steps=50)
gym.register(UNBOUNDED_ACTION, entry_point=UnboundedActionEnv, max_episode_steps=50)
gym.register(EXITS_IN_WORKER, entry_point=ExitsInWorkerEnv, max_episode_steps=50)
