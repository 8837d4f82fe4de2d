"""Tiny gymnasium environments for the reliability tests, registered when this module is imported.

Name them as ``tests.reliability.envs:<id>`` (``env.name``), so that a ``cc-train`` subprocess
imports this module, and with it the registration, before it makes the environment.
"""

import gymnasium as gym
import numpy as np

__all__ = ["NaNRewardEnv", "UnboundedActionEnv", "NAN_REWARD", "UNBOUNDED_ACTION"]

NAN_REWARD = "CCNaNReward-v0"
UNBOUNDED_ACTION = "CCUnboundedAction-v0"


class NaNRewardEnv(gym.Env):
    """A point on a line, reward ``-|x|``; from its ``nan_after``-th step on (over all episodes), a NaN reward."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, nan_after: int = 220, **kwargs) -> None:  # GymEnv passes frameskip
        self.nan_after, self.steps, self.x = nan_after, 0, 0.0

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


gym.register(NAN_REWARD, entry_point=NaNRewardEnv, max_episode_steps=50)
gym.register(UNBOUNDED_ACTION, entry_point=UnboundedActionEnv, max_episode_steps=50)
