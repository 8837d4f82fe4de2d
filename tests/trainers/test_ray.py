"""``collector=ray``: TorchRL's ``RayCollector`` on a local Ray instance the run starts (and stops).

The Ray tests are skipped where Ray is not installed (``pip install ".[ray]"``); the config checks run
everywhere.
"""

import importlib.util
import os
import signal
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from cc_torchrl.configs import ConfigError, validate
from cc_torchrl.data import make_collector
from cc_torchrl.trainers.checkpoint import latest_checkpoint, read_state
from cc_torchrl.trainers.faults import EnvCrashError
from cc_torchrl.trainers.signals import TrainingInterrupted
from tests.conftest import compose_config, tiny


def test_collector_ray_without_ray_says_which_extra_to_install(monkeypatch):
    import cc_torchrl.configs.validation as validation

    real = importlib.util.find_spec
    monkeypatch.setattr(validation.importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ConfigError) as caught:
        validate(compose_config(tiny(["collector=ray"])))
    assert str(caught.value) == ("collector.name='ray' needs Ray, which is not installed; expected pip install "
                                 "\"cc_torchrl[ray]\" (or collector=sync, multi_sync or async).")


@pytest.mark.parametrize("overrides, message", [
    (["collector.ray_address=auto"], "collector.ray_address='auto' is read by collector=ray only, not "
                                     "collector=sync; expected collector=ray, or collector.ray_address=null"),
    (["collector=ray", "collector.ray_address=' '"], "collector.ray_address=' ' is not supported; expected null "
                                                     "or a Ray address"),
])
def test_ray_address_is_checked(overrides, message):
    with pytest.raises(ConfigError, match="collector.ray_address") as caught:
        validate(compose_config(tiny(overrides)))
    assert message in str(caught.value)


@pytest.mark.parametrize("env_address, address, expected", [
    (None, None, {"num_cpus": 2}),  # a local instance
    ("10.0.0.1:6379", None, {"address": "10.0.0.1:6379"}),  # Ray's convention: RAY_ADDRESS is the cluster
    ("10.0.0.1:6379", "auto", {"address": "auto"}),  # collector.ray_address wins over it
])
def test_the_ray_collector_joins_the_cluster_ray_address_names(monkeypatch, env_address, address, expected):
    pytest.importorskip("ray")
    import torchrl.collectors.distributed as distributed

    from cc_torchrl.data.collectors import _ray_collector

    seen = {}
    monkeypatch.setattr(distributed, "RayCollector", lambda *a, ray_init_config, **kw: seen.update(ray_init_config))
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    if env_address is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", env_address)
    _ray_collector(lambda: None, None, num_workers=1, address=address, frames_per_batch=10)
    assert {k: v for k, v in seen.items() if k in ("address", "num_cpus")} == expected


@pytest.fixture
def ray():
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized(), "a Ray instance of another test is still running"
    yield ray
    if ray.is_initialized():  # the run should have stopped the instance it started
        ray.shutdown()
        pytest.fail("the run left its Ray instance running")


def test_ray_collector_trains_its_actors_get_the_pushed_weights_and_the_run_resumes(ray, tmp_path, monkeypatch):
    """A tiny run with one Ray actor: it reaches its budget, the first push of the learner's weights is
    what the actor holds before its next batch, and the run stops the Ray instance it started. Continued
    with resume=true to a larger budget, the run's frames and updates go on from its checkpoint."""
    import cc_torchrl.trainers.loop as loop

    seen = {}

    def watched(*args, **kwargs):
        collector = make_collector(*args, **kwargs)
        seen["initial"] = TensorDict.from_module(collector.policy).data.clone()
        push = collector.update_policy_weights_

        def push_and_check(*a, **k):
            pushed = TensorDict.from_module(collector.policy).data.clone()
            push(*a, **k)
            if "pushed" not in seen:  # the actor runs the push before this call (Ray keeps a caller's order)
                actor = collector.remote_collectors[0]
                seen["pushed"] = pushed
                seen["remote"] = ray.get(actor.__ray_call__.remote(
                    lambda self: TensorDict.from_module(self._policy_w_state_dict).data.clone()))
            seen["pushes"] = seen.get("pushes", 0) + 1

        collector.update_policy_weights_ = push_and_check
        return collector

    monkeypatch.setattr(loop, "make_collector", watched)
    summary = loop.train(compose_config(tiny(["collector=ray", "collector.num_workers=1", "collector.sync_every=20",
                                              "eval.episodes=0"], "td3")), tmp_path)
    assert summary["frames"] == 300
    assert seen["pushes"] == 4  # 50 updates after each of the 4 batches past init_random_frames=100
    assert not (seen["pushed"] == seen["initial"]).all(), "the learner's weights should have changed"
    torch.testing.assert_close(seen["remote"].to_dict(), seen["pushed"].to_dict())
    assert not ray.is_initialized()

    monkeypatch.undo()
    summary = loop.train(compose_config(tiny(["collector=ray", "collector.num_workers=1", "collector.sync_every=20",
                                              "eval.episodes=0", "collector.total_frames=450", "resume=true"], "td3")),
                         tmp_path)
    assert summary["frames"] == 450 and summary["resumed_from_frames"] == 300
    assert read_state(latest_checkpoint(tmp_path))["update"]["num_updates"] == 350  # 200, then 50 per batch
    assert not ray.is_initialized()


def sigterm_blocked_in_children() -> dict[int, bool]:
    """This process's children (a local Ray instance's daemons), each with whether it blocks SIGTERM."""
    blocked = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == os.getpid():
                mask = next(line for line in (stat.parent / "status").read_text().splitlines()
                            if line.startswith("SigBlk:"))
                blocked[int(stat.parent.name)] = bool(int(mask.split()[1], 16) & 1 << (signal.SIGTERM - 1))
        except (OSError, StopIteration):  # a process that ended meanwhile
            continue
    return blocked


def test_a_sigterm_as_ray_starts_reaches_the_run_and_ray_s_daemons_answer_sigterm(ray, tmp_path, monkeypatch):
    """ray.init installs SIGTERM handlers of its own (one exits the process, one shuts Ray down and exits with 1):
    a SIGTERM right after them reaches the run's handler, and the run stops at frame 0 with a checkpoint. Nothing
    is blocked while Ray starts, so its daemons answer the SIGTERM of Ray's shutdown (blocked, as they were, each
    cost Ray's one-second wait before its SIGKILL: five seconds of a stop)."""
    import cc_torchrl.trainers.loop as loop

    real_init, seen = ray.init, {}

    def init_then_signal(*args, **kwargs):
        context = real_init(*args, **kwargs)
        seen["blocked"] = sigterm_blocked_in_children()
        os.kill(os.getpid(), signal.SIGTERM)
        return context

    monkeypatch.setattr(ray, "init", init_then_signal)
    with pytest.raises(TrainingInterrupted) as caught:
        loop.train(compose_config(tiny(["collector=ray", "collector.num_workers=1", "eval.episodes=0"], "td3")),
                   tmp_path)
    assert caught.value.signum == signal.SIGTERM and caught.value.frames == 0
    assert read_state(latest_checkpoint(tmp_path))["frames"] == 0
    assert seen["blocked"], "the local Ray instance's daemons should be this process's children"
    assert not any(seen["blocked"].values()), seen["blocked"]
    assert not ray.is_initialized()


def test_an_environment_that_raises_in_a_ray_actor_is_named_in_one_line(ray, tmp_path):
    import tests.reliability.envs as envs
    from cc_torchrl.trainers.loop import train

    overrides = ["collector=ray", "collector.num_workers=1", f"env.name=tests.reliability.envs:{envs.STEP_RAISES}",
                 "eval.episodes=0"]
    with pytest.raises(EnvCrashError) as caught:
        train(compose_config(tiny(overrides, "td3")), tmp_path)
    message = str(caught.value)
    assert "raised in step() in a Ray collector actor after frame" in message, message
    assert "(RuntimeError: simulator lost at step 230)" in message, message
    assert "\n" not in message
    assert not ray.is_initialized()


def test_the_pid_of_a_dead_ray_actor_is_read_from_the_message_ray_builds():
    """Ray keeps a dead actor's pid in its ActorDiedError's text only: the pattern the run reads it with, against
    the message Ray itself writes (a RayTaskError's ``pid=`` is not a dead actor's pid line)."""
    pytest.importorskip("ray")
    from ray._raylet import ActorID
    from ray.core.generated.common_pb2 import ActorDiedErrorContext
    from ray.exceptions import ActorDiedError, RayTaskError

    from cc_torchrl.trainers.fault_translation import RAY_PID

    died = ActorDiedError(ActorDiedErrorContext(class_name="RayCollector", actor_id=ActorID.from_random().binary(),
                                                pid=4321, error_message="its worker process has died"))
    assert RAY_PID.search(str(died))[1] == "4321"
    assert RAY_PID.search(str(RayTaskError("collect", "Traceback (most recent call last):\n", RuntimeError()))) is None


def test_an_environments_call_is_read_from_the_traceback_text_ray_sends():
    """A Ray task's exception reaches the run with its traceback as text: env_error_in finds the environment's
    call in the text Ray formats, for the error and for its as_instanceof_cause() copy."""
    pytest.importorskip("ray")
    import traceback

    from ray._private.utils import format_error_message
    from ray.exceptions import RayTaskError

    from cc_torchrl.trainers.fault_translation import env_error_in

    class Simulator:
        def step(self):
            raise RuntimeError("simulator lost")

    try:
        Simulator().step()
    except RuntimeError as err:
        raised = RayTaskError("collect", format_error_message(traceback.format_exc(), task_exception=True), err)
    assert env_error_in(str(raised)) == ("step()", "RuntimeError: simulator lost")
    assert env_error_in(str(raised.as_instanceof_cause())) == ("step()", "RuntimeError: simulator lost")
