"""Smoke runs of the whole pipeline: every loss, both replay kinds, both target updaters."""

import json
import math

import pytest

from cc_torchrl.trainers.loop import ConfigError, train
from tests.conftest import compose_config, tiny

SUMMARY_KEYS = {"frames", "wall_time_s", "fps", "eval_return_mean", "eval_return_std", "best_eval_return",
                "resumed_from_frames", "seed", "loss", "env"}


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
    assert summary["frames"] == 300 and math.isnan(summary["eval_return_mean"])


def test_resume_continues_a_stopped_run(tmp_path):
    first = compose_config(tiny(["collector.total_frames=150"]))
    train(first, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == 150
    resumed = compose_config(tiny(["resume=true"]))
    train(resumed, tmp_path)
    check_run(tmp_path, "sac", frames=300, resumed_from=150)


def test_resume_without_checkpoint_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="no checkpoint to resume"):
        train(compose_config(tiny(["resume=true"])), tmp_path)
    assert not (tmp_path / "summary.json").exists()
