"""load_agent: the policy a run trained, its environment, act, export; the best checkpoint; bad checkpoints."""

import shutil

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from cc_torchrl import load_agent
from cc_torchrl.agent import AgentError
from cc_torchrl.trainers.checkpoint import read_manifest, save_best
from cc_torchrl.trainers.evaluation import run_episodes
from tests.agent_runs import trained_run


@pytest.fixture(scope="module")
def sac(tmp_path_factory):
    return trained_run(tmp_path_factory, "sac_video")


@pytest.fixture(scope="module")
def td3(tmp_path_factory):
    return trained_run(tmp_path_factory, "td3_norm")


@pytest.fixture(scope="module")
def sd3(tmp_path_factory):
    return trained_run(tmp_path_factory, "sd3_short")


def test_the_best_checkpoint_is_kept_and_named_in_the_summary(sac):
    run_dir, summary = sac
    best = summary["best_checkpoint"]
    curve_best = max(summary["best_eval_return"], summary["eval_return_mean"])
    assert best["path"] == "checkpoints/best" and best["eval_return"] == pytest.approx(curve_best)
    assert best["frames"] in (150, 300)
    names = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert names == ["best", "frames_000000000150", "frames_000000000300"]  # beside the newest (keep=2)
    assert read_manifest(run_dir / best["path"])["eval_return"] == best["eval_return"]


def test_load_agent_acts_like_the_run(sac):
    run_dir, summary = sac
    agent = load_agent(run_dir)
    assert agent.frames == 300 and agent.config.loss.name == "sac" and agent.checkpoint.name == "frames_000000000300"
    env = agent.make_env()
    obs = env.reset()["observation"]
    action = agent.act(obs)
    assert isinstance(action, torch.Tensor) and action.shape == (1,) and bool((action.abs() <= 2).all())
    batch = np.random.default_rng(0).normal(size=(4, 3))
    actions = agent.act(batch)
    assert isinstance(actions, np.ndarray) and actions.shape == (4, 1)
    assert np.allclose(actions[1], agent.act(batch[1]), atol=1e-6)
    # deterministic: the same observation, the same action
    assert torch.equal(agent.act(obs), action)
    rollout = env.rollout(20, agent.policy)
    assert rollout["next", "reward"].shape == (20, 1) and "pixels" not in rollout.keys(True)
    with pytest.raises(AgentError, match=r"observation of shape \(2, 4\) is not supported; expected \[\.\.\., 3\]"):
        agent.act(np.zeros((2, 4)))


@pytest.mark.parametrize("run", ["sac", "td3"])
def test_the_best_agent_replays_the_run_s_own_evaluation(run, request):
    """The run's evaluation at the best checkpoint's frames, replayed by the loaded policy on a fresh copy of the
    evaluation environment: the same return, to the last bit (TD3's run normalizes its observations in the
    environment while training, in the policy here). The run evaluated one episode every 150 frames on one
    environment; a Pendulum episode draws random numbers only at its reset, so the k-th episode starts where the
    k-th evaluation's did, whichever policy played the ones before."""
    run_dir, summary = request.getfixturevalue(run)
    agent = load_agent(run_dir, "best")
    best = summary["best_checkpoint"]
    assert agent.frames == best["frames"] and agent.eval_return == best["eval_return"]
    episodes = run_episodes(agent.make_env(), agent.policy, best["frames"] // 150, agent.max_episode_steps)
    ret, steps = episodes[-1]
    assert steps == 50 and ret == best["eval_return"]


def test_normalization_is_part_of_the_policy(td3):
    run_dir, _ = td3
    agent = load_agent(run_dir)
    assert agent.policy.normalizes
    obs = torch.randn(3, 3)
    inner = TensorDict({"observation": (obs - agent.policy.loc) / agent.policy.scale}, [3])
    from torchrl.envs import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = agent.policy.policy(inner)["action"]
    assert torch.equal(agent.act(obs), expected)
    assert not torch.equal(agent.policy.scale, torch.ones(3))  # the statistics are the run's, not identity


@pytest.mark.parametrize("run", ["sac", "td3", "sd3"])
def test_export_gives_the_agent_s_actions(run, request, tmp_path):
    run_dir, _ = request.getfixturevalue(run)
    agent = load_agent(run_dir)
    path = agent.export(tmp_path / "policy.pt2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt2"]
    program = torch.export.load(str(path)).module()
    obs = torch.randn(7, 3) * 2
    assert torch.equal(program(obs), agent.act(obs))
    assert torch.equal(program(obs[:1]), agent.act(obs[:1]))  # any batch size


def test_load_agent_refuses_what_is_not_an_intact_checkpoint(sac, tmp_path):
    run_dir, _ = sac
    with pytest.raises(AgentError, match=r"run_dir='.*missing' is not a directory; expected the directory of a "):
        load_agent(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(AgentError, match=r"holds no checkpoint .*; expected the directory of a cc-train run"):
        load_agent(tmp_path / "empty")
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    shutil.rmtree(copy / "checkpoints" / "best")
    with pytest.raises(AgentError, match=r"checkpoint='best' but .* has no best checkpoint .*no evaluation ran"):
        load_agent(copy, "best")
    newest = copy / "checkpoints" / "frames_000000000300"
    with open(newest / "state.pt", "r+b") as f:
        f.truncate(100)
    with pytest.raises(AgentError, match=r"checkpoint='checkpoints/frames_000000000300' \(.*\) is damaged: state.pt "
                                         r"is 100 bytes, expected \d+; expected a checkpoint that matches"):
        load_agent(copy, "checkpoints/frames_000000000300")
    assert load_agent(copy).frames == 150  # 'last' skips the damaged newest, as resume=true does
    with open(copy / "checkpoints" / "frames_000000000150" / "state.pt", "r+b") as f:
        f.truncate(100)
    with pytest.raises(AgentError, match=r"checkpoint='last': no checkpoint in .* is intact \(the newest, "
                                         r"frames_000000000300: state.pt is 100 bytes"):
        load_agent(copy)
    with pytest.raises(AgentError, match=r"checkpoint='nowhere' is not a checkpoint folder"):
        load_agent(copy, "nowhere")


class _Payload:
    ran = False

    def __reduce__(self):
        return (_mark_ran, ())


def _mark_ran():
    _Payload.ran = True
    return {}


def test_a_checkpoint_is_read_without_unpickling_code(tmp_path):
    """A state.pt that would run code when unpickled, with a matching manifest: refused, and the code never runs."""
    save_best(tmp_path, 100, 0.0, {"frames": 100, "config": _Payload()})
    with pytest.raises(AgentError, match=r"checkpoint='best' \(.*\) cannot be read: state.pt does not load as plain "
                                         r"tensors and values"):
        load_agent(tmp_path, "best")
    assert not _Payload.ran


def test_a_resumed_run_keeps_its_best_and_a_new_run_drops_an_earlier_one(tmp_path):
    import json

    from cc_torchrl.trainers.loop import train
    from tests.conftest import compose_config, tiny

    def summary():
        return json.loads((tmp_path / "summary.json").read_text())

    train(compose_config(tiny(["collector.total_frames=150", "logger=none"])), tmp_path)
    assert summary()["best_checkpoint"]["frames"] == 150
    train(compose_config(tiny(["resume=true", "logger=none"])), tmp_path)  # on to 300 frames
    resumed = summary()
    assert resumed["best_checkpoint"]["eval_return"] == resumed["best_eval_return"]  # the best of both segments
    save_best(tmp_path, 10**6, 1e9, {"frames": 10**6})  # a best no evaluation of a new run would beat
    train(compose_config(tiny(["collector.total_frames=150", "logger=none"])), tmp_path)  # a new run, same directory
    fresh = summary()
    assert fresh["best_checkpoint"] == {"path": "checkpoints/best", "frames": 150,
                                        "eval_return": fresh["best_eval_return"]}


def test_onnx_export_where_onnx_is_installed(sac, tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxscript")
    import onnx

    agent = load_agent(sac[0])
    path = agent.export(tmp_path / "policy.onnx")
    onnx.checker.check_model(onnx.load(str(path)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.onnx"]
    ort = pytest.importorskip("onnxruntime")
    obs = np.random.default_rng(1).normal(size=(6, 3)).astype(np.float32)
    [actions] = ort.InferenceSession(str(path)).run(["action"], {"observation": obs})
    assert np.allclose(actions, agent.act(obs), atol=1e-5)
