"""The float32 cast before TorchRL: the same observations as TorchRL's ``DoubleToFloat``, and what it leaves."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, TransformedEnv
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import OrnsteinUhlenbeckProcessModule

from cc_torchrl.envs import make_env
from cc_torchrl.trainers.builders import build_loss, build_policy
from cc_torchrl.trainers.loop import reads_episode_starts, train
from tests.conftest import compose_config, run_benchmark, tiny


def _transforms(env):
    return list(env.transform) if isinstance(env.transform, Compose) else [env.transform]


def _doubletofloat_env(name):
    env = TransformedEnv(GymEnv(name), DoubleToFloat())
    env.append_transform(InitTracker())
    return env


@pytest.mark.parametrize("name", ["Hopper-v5", "InvertedPendulum-v5", "Pendulum-v1"])
def test_observations_are_doubletofloat_s_step_for_step(name):
    """Same seed, same actions, across terminations and resets: every entry equal, float32."""
    ours, theirs = make_env(name, seed=3), _doubletofloat_env(name)
    theirs.set_seed(3)
    torch.manual_seed(0)
    actions = ours.action_spec.rand(torch.Size([300]))
    a, b = ours.reset(), theirs.reset()
    resets = 0
    for action in actions:
        a["action"], b["action"] = action, action.clone()
        a, b = ours.step(a), theirs.step(b)
        for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "terminated"),
                    ("next", "truncated"), "is_init"):
            assert a[key].dtype == b[key].dtype, key
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=lambda m, k=key: f"{k}: {m}")
        a, b = ours.step_mdp(a), theirs.step_mdp(b)
        if a["done"].any():
            resets += 1
            a, b = ours.reset(), theirs.reset()
    assert a["observation"].dtype == torch.float32
    if name == "Hopper-v5":
        assert resets > 0  # random actions end Hopper's episodes: the resets were compared too


def test_mujoco_needs_no_doubletofloat_transform():
    env = make_env("HalfCheetah-v5", seed=0)
    assert not any(isinstance(t, DoubleToFloat) for t in _transforms(env))
    assert env.observation_spec["observation"].dtype == torch.float32


class _Float64Env(gym.Env):
    """Float64 observations and a float64 action: the cast covers the first, DoubleToFloat the second."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 2), {}

    def step(self, action):
        assert action.dtype == np.float64
        return self.np_random.uniform(-1, 1, 2), float(action[0]), False, False, {}


gym.register("CCFloat64Action-v0", entry_point=_Float64Env, max_episode_steps=20)


def test_float64_actions_still_get_doubletofloat():
    env = make_env("CCFloat64Action-v0", seed=0)
    assert any(isinstance(t, DoubleToFloat) for t in _transforms(env))
    assert env.action_spec.dtype == torch.float32 and env.observation_spec["observation"].dtype == torch.float32
    td = env.rollout(5)
    assert td["next", "observation"].dtype == torch.float32 and td["action"].dtype == torch.float32


def test_env_step_benchmark_writes_its_table(tmp_path):
    out, data = tmp_path / "env_step.md", tmp_path / "env_step.json"
    run_benchmark("env_step", "--envs", "Pendulum-v1", "--rounds", "1", "--frames", "50", "--threads", "1",
                  "--markdown", str(out), "--json", str(data))
    assert out.read_text().startswith("Command: `python -m benchmarks.env_step --envs Pendulum-v1")
    rows = [line for line in out.read_text().splitlines() if line.startswith("| Pendulum-v1 |")]
    assert len(rows) == 1
    row = json.loads(data.read_text())["rows"][0]
    assert all(row[f"{key} frames/s"] > 0 for key in ("before", "after", "after, OU", "TorchRL floor"))


@pytest.mark.parametrize(("loss", "overrides", "reads"), [
    ("ddpg", ["loss.exploration=ou"], True),
    ("ddpg", [], False), ("td3", [], False), ("sac", [], False), ("sd3", [], False),
])
def test_only_a_policy_that_resets_on_episode_starts_gets_an_init_tracker(loss, overrides, reads):
    cfg = compose_config(tiny(overrides, loss))
    env = make_env(cfg.env.name, seed=0, track_episode_starts=False)
    policy = build_policy(build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name), cfg.loss, env)
    assert reads_episode_starts(policy) is reads


def test_torchrl_s_ou_module_counts_as_reading_episode_starts():
    env = make_env("Pendulum-v1", seed=0)
    assert reads_episode_starts(TensorDictSequential(RandomPolicy(env.action_spec),
                                                     OrnsteinUhlenbeckProcessModule(spec=env.action_spec)))
    assert not reads_episode_starts(TensorDictSequential(RandomPolicy(env.action_spec)))


@pytest.mark.parametrize("copies", [1, 2])
def test_ou_runs_reset_their_noise_at_episode_starts(tmp_path, copies):
    """The OU module warns (an error here) where it finds no ``is_init``: the run's environments have one."""
    summary = train(compose_config(tiny(["loss.exploration=ou", f"collector.num_envs={copies}", "eval.episodes=0"],
                                        "ddpg")), tmp_path)
    assert summary["frames"] == 300
