"""Smoke runs of the whole pipeline: every loss, both replay kinds, both target updaters (resuming a run: in
``tests/test_resume.py``)."""

import json
import math

import pytest
import torch

from cc_torchrl.configs import ConfigError
from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny

SUMMARY_KEYS = {"frames", "wall_time_s", "fps", "eval_return_mean", "eval_return_std", "best_eval_return",
                "best_checkpoint", "resumed_from_frames", "segments", "seed", "seeds", "health_warnings", "loss", "env",
                "phase_seconds"}


def check_run(run_dir, loss, frames=300, resumed_from=0):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert set(summary) == SUMMARY_KEYS
    assert summary["frames"] == frames and summary["loss"] == loss and summary["env"] == "Pendulum-v1"
    assert summary["resumed_from_frames"] == resumed_from
    # a 50-step Pendulum episode returns between 50 * -16.3 and 0
    assert -16.3 * 50 <= summary["eval_return_mean"] <= 0 and math.isfinite(summary["eval_return_std"])
    assert summary["best_eval_return"] >= summary["eval_return_mean"]
    assert (run_dir / "learning_curve.png").stat().st_size > 1000
    assert any((run_dir / "logs").rglob("*.csv")), "the CSV logger wrote nothing"
    # the loop's steps: all of them ran (tiny() evaluates and checkpoints), within the wall time
    phases = summary["phase_seconds"]
    assert set(phases) == {"collect", "store", "update", "report", "evaluate", "checkpoint"}
    assert min(phases.values()) > 0 and sum(phases.values()) <= summary["wall_time_s"] + 1e-3
    return summary


@pytest.mark.parametrize("loss", ["ddpg", "td3", "sac", "sd3"])
@pytest.mark.parametrize("combo", [("uniform", "soft"), ("prioritized", "hard")])
def test_tiny_run(tmp_path, loss, combo):
    replay, updater = combo
    cfg = compose_config(tiny([f"replay={replay}", f"target_updater={updater}", "target_updater.interval=10"], loss))
    train(cfg, tmp_path)
    check_run(tmp_path, loss)


def test_sd3_sequential_and_ddpg_ou(tmp_path):
    train(compose_config(tiny(["loss.sequential=true"], "sd3")), tmp_path / "sd3")
    check_run(tmp_path / "sd3", "sd3")
    train(compose_config(tiny(["loss.exploration=ou", "env.normalize_observations=true",
                               "env.normalization_frames=50", "env.reward_scale=0.1"], "ddpg")), tmp_path / "ddpg")
    check_run(tmp_path / "ddpg", "ddpg")


def test_memmap_storage_and_no_logger(tmp_path):
    train(compose_config(tiny(["replay.storage=memmap", "logger=none", "optim.utd_ratio=0.5",
                               "optim.max_grad_norm=1.0", "eval.episodes=0"])), tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["frames"] == 300 and summary["eval_return_mean"] is None  # strict JSON: null, not NaN
    assert "NaN" not in (tmp_path / "summary.json").read_text()


def test_sac_evaluates_with_the_tanh_of_its_mean():
    from torchrl.envs import ExplorationType, set_exploration_type

    from cc_torchrl.envs import make_env
    from cc_torchrl.trainers.builders import build_loss, build_policy

    cfg = compose_config(tiny())
    env = make_env("Pendulum-v1", seed=0)
    loss = build_loss(cfg.loss, cfg.network, env, env_name="Pendulum-v1")
    policy = build_policy(loss, cfg.loss, env)
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        acted = policy(td.clone())
    low, high = env.action_spec.space.low, env.action_spec.space.high
    expected = low + (high - low) * (acted["loc"].tanh() + 1) / 2
    torch.testing.assert_close(acted["action"], expected)
    with set_exploration_type(ExplorationType.RANDOM):
        sampled = torch.stack([policy(td.clone())["action"] for _ in range(20)])
    assert sampled.std() > 0, "exploration samples the policy"


@pytest.mark.parametrize("name", ["tensorboard", "wandb"])
def test_logger_without_its_package_is_a_clear_error(tmp_path, name, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda pkg, *a: None if pkg == name else real(pkg, *a))
    with pytest.raises(ConfigError, match=rf"pip install 'cc_torchrl\[{name}\]'"):
        train(compose_config(tiny([f"logger={name}"])), tmp_path)


def test_tensorboard_logger(tmp_path):
    """... and its events are on disk when the run returns: cc-train's console script ends with os._exit (end_after),
    so nothing may be left to a writer's finalizer."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(compose_config(tiny(["logger=tensorboard", "collector.total_frames=150"])), tmp_path)
    (events,) = (tmp_path / "logs").rglob("events.out.tfevents*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    assert [event.step for event in accumulator.Scalars("eval/return_mean")] == [150]
