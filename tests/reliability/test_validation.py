"""Bad input is refused before any work, with one message naming the key, the value and what was expected."""

import dataclasses
import math
import re
from pathlib import Path

import pytest
import torch

from cc_torchrl.configs import GROUP_SCHEMAS, ConfigError, HealthConfig, TrainConfig
from cc_torchrl.configs.devices import resolve_device
from cc_torchrl.configs.schema import CheckpointConfig, EvalConfig
from cc_torchrl.algorithms.sac import max_entropy
from cc_torchrl.configs.validation import _checks, check_with_env, validate
from cc_torchrl.envs import EnvError, check_env, make_env
from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny
from tests.reliability.envs import IMAGE_OBSERVATION, INT_OBSERVATION, MATRIX_ACTION, UNBOUNDED_ACTION

CONF = Path(__file__).resolve().parents[2] / "conf"

#: (loss, overrides on top of the tiny run, the exact message). The tiny run has 300 frames in
#: batches of 50, 100 random frames, batch 32, a 1000-transition buffer.
BAD_INPUTS = [
    # ranges, one key at a time
    ("sac", ["target_updater.tau=0"], "target_updater.tau=0.0 is not supported; expected a number in (0, 1]."),
    ("sac", ["target_updater.tau=1.5"], "target_updater.tau=1.5 is not supported; expected a number in (0, 1]."),
    ("sac", ["loss.gamma=1"], "loss.gamma=1.0 is not supported; expected a number in [0, 1)."),
    ("td3", ["loss.gamma=-0.1"], "loss.gamma=-0.1 is not supported; expected a number in [0, 1)."),
    ("sac", ["optim.lr=0"], "optim.lr=0.0 is not supported; expected a number > 0."),
    ("sac", ["optim.lr=nan"], "optim.lr=nan is not supported; expected a number > 0."),
    ("sac", ["optim.critic_lr=-0.001"], "optim.critic_lr=-0.001 is not supported; expected null or a number > 0."),
    ("sac", ["optim.alpha_lr=inf"], "optim.alpha_lr=inf is not supported; expected null or a number > 0."),
    ("sac", ["optim.batch_size=0"], "optim.batch_size=0 is not supported; expected an integer >= 1."),
    ("sac", ["optim.utd_ratio=0"], "optim.utd_ratio=0.0 is not supported; expected a number > 0."),
    ("sac", ["optim.max_grad_norm=0"], "optim.max_grad_norm=0.0 is not supported; expected null or a number > 0."),
    ("sac", ["collector.total_frames=0"],
     "collector.total_frames=0 is not supported; expected null or an integer >= 1."),
    ("sac", ["collector.frames_per_batch=0"],
     "collector.frames_per_batch=0 is not supported; expected an integer >= 1."),
    ("sac", ["collector.init_random_frames=-1"],
     "collector.init_random_frames=-1 is not supported; expected an integer >= 0."),
    ("sac", ["replay.alpha=-0.5"], "replay.alpha=-0.5 is not supported; expected a number >= 0."),
    ("sac", ["replay.beta=1.5"], "replay.beta=1.5 is not supported; expected a number in [0, 1]."),
    ("sac", ["replay.eps=0"], "replay.eps=0.0 is not supported; expected a number > 0."),
    ("sd3", ["loss.num_samples=0"], "loss.num_samples=0 is not supported; expected an integer >= 1."),
    ("sd3", ["loss.beta=-1"], "loss.beta=-1.0 is not supported; expected null or a number >= 0."),
    ("td3", ["loss.policy_noise=-0.1"], "loss.policy_noise=-0.1 is not supported; expected a number >= 0."),
    ("ddpg", ["loss.ou_sigma=-0.2"], "loss.ou_sigma=-0.2 is not supported; expected a number >= 0."),
    ("td3", ["loss.exploration_noise=-0.1"],
     "loss.exploration_noise=-0.1 is not supported; expected a number >= 0."),
    ("sac", ["loss.alpha_init=0"], "loss.alpha_init=0.0 is not supported; expected a number > 0."),
    ("sac", ["loss.target_entropy=high"],
     "loss.target_entropy='high' is not supported; expected 'auto' or a finite number."),
    ("td3", ["loss.policy_delay=0"], "loss.policy_delay=0 is not supported; expected an integer >= 1."),
    ("sac", ["loss.loss_function=huber"],
     "loss.loss_function='huber' is not supported; expected one of 'l2', 'l1', 'smooth_l1'."),
    ("sac", ["network.hidden_sizes=[32,0]"],
     "network.hidden_sizes=[32, 0] is not supported; expected a non-empty list of integers >= 1."),
    ("sac", ["env.reward_scale=0"], "env.reward_scale=0.0 is not supported; expected a number > 0."),
    ("sac", ["eval.episodes=-1"], "eval.episodes=-1 is not supported; expected an integer >= 0."),
    ("sac", ["checkpoint.keep=0"], "checkpoint.keep=0 is not supported; expected an integer >= 1."),
    ("sac", ["target_updater=hard", "target_updater.interval=0"],
     "target_updater.interval=0 is not supported; expected an integer >= 1."),
    ("sac", ["seed=-1"], "seed=-1 is not supported; expected an integer in [0, 2147483647]."),
    ("sac", [f"seed={2**64}"], f"seed={2**64} is not supported; expected an integer in [0, 2147483647]."),
    ("sac", ["env.normalize_observations=true", "env.normalization_frames=1"],
     "env.normalization_frames=1 is not supported; expected an integer >= 2."),
    ("sac", ["device=tpu"], "device='tpu' is not supported (not a device name); expected auto, cpu or an existing "
                            "device."),
    # keys that must agree with each other
    ("sac", ["collector.init_random_frames=300"],
     "collector.init_random_frames=300 leaves no frame to learn from with collector.total_frames=300; "
     "expected fewer than 300."),
    ("sac", ["collector.total_frames=null", "env.default_frames=300", "collector.init_random_frames=500"],
     "collector.init_random_frames=500 leaves no frame to learn from with env.default_frames=300; "
     "expected fewer than 300."),
    ("sac", ["optim.batch_size=400", "collector.init_random_frames=0"],
     "optim.batch_size=400 is larger than collector.total_frames=300, so no batch is ever sampled; "
     "expected at most 300."),
    ("sac", ["collector.total_frames=5000", "optim.batch_size=2000"],
     "optim.batch_size=2000 is larger than replay.size=1000, so no batch is ever sampled; expected at most 1000."),
    ("sac", ["collector.total_frames=310"],
     "collector.total_frames=310 is not a whole number of batches of collector.frames_per_batch=50; expected a "
     "multiple of 50 (such as 300 or 350)."),
    ("sac", ["collector.total_frames=null", "env.default_frames=320"],
     "env.default_frames=320 is not a whole number of batches of collector.frames_per_batch=50; expected a "
     "multiple of 50 (such as 300 or 350)."),
    ("sac", ["collector.frames_per_batch=500"],
     "collector.frames_per_batch=500 is larger than collector.total_frames=300; expected at most 300."),
    ("sac", ["eval.every=20"],
     "eval.every=20 is shorter than collector.frames_per_batch=50 (evaluations run between batches); "
     "expected at least 50, or eval.episodes=0."),
    ("sac", ["checkpoint.every=20"],
     "checkpoint.every=20 is shorter than collector.frames_per_batch=50 (checkpoints are written between "
     "batches); expected at least 50, or 0 to turn them off."),
    ("td3", ["collector=multi_sync", "collector.num_workers=3"],
     "collector.frames_per_batch=50 does not split over collector.num_workers=3; expected a multiple of 3."),
    ("sac", ["loss.min_alpha=0.5", "loss.max_alpha=0.1"],
     "loss.min_alpha=0.5 is above loss.max_alpha=0.1; expected min_alpha <= max_alpha."),
    ("sac", ["loss.max_alpha=0.5"],
     "loss.alpha_init=1.0 is outside [loss.min_alpha, loss.max_alpha] = [null, 0.5]; expected an initial "
     "temperature inside the clamp."),
    # keys that must agree with the environment (Pendulum's action box is [-2, 2])
    ("sac", ["loss.target_entropy=5"],
     "loss.target_entropy=5 is at or above 1.39 nats, the most that an action in the box of Pendulum-v1 can have "
     "(the uniform distribution's, sum(log(high - low)) over its 1 dimensions); the temperature would grow without "
     "end; expected a number below 1.39, or 'auto' (-dim(A))."),
    ("sac", ["loss.target_entropy=1.3863", "collector.num_envs=2"],
     "loss.target_entropy=1.3863 is at or above 1.39 nats, the most that an action in the box of Pendulum-v1 can "
     "have (the uniform distribution's, sum(log(high - low)) over its 1 dimensions); the temperature would grow "
     "without end; expected a number below 1.39, or 'auto' (-dim(A))."),
    ("td3", ["loss.name=sac"],
     "loss.name='sac' does not match the composed loss group (TD3LossConfig); expected the composed loss's own "
     "name (choose a loss with loss=sac, not loss.name)."),
]


@pytest.mark.parametrize("loss, overrides, message", BAD_INPUTS, ids=[" ".join(o) for _, o, _ in BAD_INPUTS])
def test_bad_input_is_refused_before_anything_is_written(tmp_path, loss, overrides, message):
    cfg = compose_config(tiny(overrides, loss))
    with pytest.raises(ConfigError) as caught:
        train(cfg, tmp_path)
    assert str(caught.value) == message
    assert "\n" not in str(caught.value)
    assert list(tmp_path.iterdir()) == [], "a refused run wrote something"


@pytest.mark.skipif(torch.cuda.device_count() >= 100, reason="a machine with 100 GPUs")
def test_a_device_that_does_not_exist_is_refused():
    cfg = compose_config(tiny(["device=cuda:99"]))
    reason = "no CUDA device on this machine" if not torch.cuda.is_available() else (
        f"this machine has {torch.cuda.device_count()} CUDA device(s)")
    with pytest.raises(ConfigError, match=re.escape(f"device='cuda:99' is not supported ({reason}")):
        validate(cfg)


BAD_ENVS = [
    ("Pendulum-v9", r"env.name='Pendulum-v9' is not a registered gymnasium environment \(.*v9.*\); expected a "
                    r"gymnasium id such as 'Pendulum-v1' or 'my_package.envs:MyEnv-v0'\.$"),
    ("no_such_module:Foo-v0", r"env.name='no_such_module:Foo-v0' is not a registered gymnasium environment "
                              r"\(No module named 'no_such_module'\)"),
    ("CartPole-v1", r"env.name='CartPole-v1' has action space Discrete\(2\); expected a bounded continuous "
                    r"gymnasium Box \(float, finite low < high in every dimension\)\.$"),
    (f"tests.reliability.envs:{UNBOUNDED_ACTION}",
     rf"env.name='tests.reliability.envs:{UNBOUNDED_ACTION}' has action space Box\(-inf, inf, \(1,\), float32\); "
     r"expected a bounded continuous gymnasium Box"),
    (f"tests.reliability.envs:{INT_OBSERVATION}",
     rf"env.name='tests.reliability.envs:{INT_OBSERVATION}' has observation space Box\(-10, 10, \(2,\), int64\); "
     r"expected a flat float gymnasium Box \(one float vector per step\)\.$"),
    (f"tests.reliability.envs:{IMAGE_OBSERVATION}",
     rf"env.name='tests.reliability.envs:{IMAGE_OBSERVATION}' has observation space Box\(-10.0, 10.0, \(2, 2\), "
     r"float32\); expected a flat float gymnasium Box"),
    (f"tests.reliability.envs:{MATRIX_ACTION}",
     rf"env.name='tests.reliability.envs:{MATRIX_ACTION}' has action space Box\(-1.0, 1.0, \(2, 2\), float32\); "
     r"expected a flat \(one-dimensional\) bounded continuous gymnasium Box\.$"),
    (".foo:Bar-v0", r"env.name='.foo:Bar-v0' names module '.foo', whose import failed \(TypeError: the 'package' "
                    r"argument is required .*\); expected an importable module path such as 'my_package.envs'\.$"),
    ("cc_test_broken_module:Bar-v0",
     r"env.name='cc_test_broken_module:Bar-v0' names module 'cc_test_broken_module', whose import failed "
     r"\(RuntimeError: broken on purpose\); expected an importable module path such as 'my_package.envs'\.$"),
]


@pytest.fixture
def broken_module(tmp_path_factory, monkeypatch):
    """An importable module that raises on import (written here: the doctest collector imports every module of
    tests/)."""
    folder = tmp_path_factory.mktemp("modules")
    (folder / "cc_test_broken_module.py").write_text('raise RuntimeError("broken on purpose")\n')
    monkeypatch.syspath_prepend(str(folder))
    return folder


@pytest.mark.parametrize("name, pattern", BAD_ENVS, ids=[n for n, _ in BAD_ENVS])
def test_bad_environment_is_refused_naming_it_and_its_space(tmp_path, broken_module, name, pattern):
    with pytest.raises(EnvError, match=pattern):
        check_env(name)
    with pytest.raises(EnvError, match=pattern):
        train(compose_config(tiny([f"env.name={name}"])), tmp_path)
    assert list(tmp_path.iterdir()) == [], "a refused run wrote something"


def _all_schemas():
    yield TrainConfig
    yield EvalConfig
    yield CheckpointConfig
    yield HealthConfig
    for options in GROUP_SCHEMAS.values():
        yield from options.values()


#: fields whose type is their whole range
FREE = {"project", "loss", "env", "network", "replay", "target_updater", "collector", "optim", "logger", "eval",
        "checkpoint", "health"}


@pytest.mark.parametrize("num_envs", [1, 3])
def test_the_entropy_bound_is_the_uniform_distributions(num_envs):
    cfg = compose_config(tiny([f"collector.num_envs={num_envs}"], "sac"))
    env = make_env("Pendulum-v1", seed=0, num_envs=num_envs)
    assert max_entropy(env) == pytest.approx(math.log(4.0))  # one copy's box, [-2, 2]
    cfg.loss.target_entropy = 1.38  # just below log 4: reachable
    check_with_env(cfg, env)
    cfg.loss.target_entropy = 1.39
    with pytest.raises(ConfigError, match=r"^loss.target_entropy=1.39 is at or above 1.39 nats"):
        check_with_env(cfg, env)


def test_the_largest_seed_runs(tmp_path):
    summary = train(compose_config(tiny(["seed=2147483647", "collector.total_frames=150", "eval.episodes=1",
                                         "eval.every=150"])), tmp_path)
    assert summary["frames"] == 150 and summary["seeds"]["eval_env"] == 2147483647 + 10_000


def test_normalization_from_two_frames_runs(tmp_path):
    summary = train(compose_config(tiny(["env.normalize_observations=true", "env.normalization_frames=2",
                                         "collector.total_frames=150"])), tmp_path)
    assert summary["frames"] == 150 and math.isfinite(summary["eval_return_mean"])


@pytest.mark.parametrize("schema", list(_all_schemas()), ids=lambda s: s.__name__)
def test_every_key_has_a_range(schema):
    checks = _checks(schema)
    for f in dataclasses.fields(schema):
        if f.name in FREE or f.type in ("bool", bool):
            continue
        assert f.name in checks, f"{schema.__name__}.{f.name} has no range"


@pytest.mark.parametrize("group, option", [(g, p.stem) for g in [*GROUP_SCHEMAS, "experiment"]
                                           for p in sorted((CONF / g).glob("*.yaml"))])
def test_every_shipped_option_validates(group, option):
    # the paper presets warm up for 10k frames: they are meant for the MuJoCo tasks' 1M frames
    validate(compose_config([f"{group}={option}", *(["env=hopper"] if group == "experiment" else [])]))


@pytest.mark.parametrize("available, expected", [(True, "cuda"), (False, "cpu")])
def test_device_auto_takes_cuda_where_there_is_one(monkeypatch, available, expected):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: available)
    assert resolve_device("auto") == torch.device(expected)
