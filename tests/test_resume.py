"""``resume=true`` from the command line: the run's own config, the overrides given now applied where a
resume may change them, refused (exit 2, one line) where they would invalidate the checkpoint, and the
run's command line kept in its directory."""

import json

import pytest
import yaml

from cc_torchrl.configs import ConfigError
from cc_torchrl.trainers.resume import is_free, resumed_config
from tests.conftest import compose_config, tiny
from tests.reliability.helpers import run_cc_train

FIRST = tiny(["collector.total_frames=150", "eval.episodes=0", "checkpoint.every=0"], "td3")


def test_resume_keeps_the_run_and_applies_what_may_change(tmp_path):
    run = tmp_path / "run"
    assert run_cc_train(*FIRST, f"hydra.run.dir={run}", cwd=tmp_path).returncode == 0
    hydra_dir = run / ".hydra"
    first = (hydra_dir / "overrides.yaml").read_text()

    # nothing given: the run's own budget (150), not the default environment's 8,000 frames
    same = run_cc_train(f"hydra.run.dir={run}", "resume=true", cwd=tmp_path)
    assert same.returncode == 0, same.stderr[-3000:]
    assert json.loads((run / "summary.json").read_text())["frames"] == 150
    assert "nothing to train (set a larger collector.total_frames to train on)" in same.stdout
    assert yaml.safe_load((hydra_dir / "config.yaml").read_text())["loss"]["name"] == "td3"

    more = run_cc_train(f"hydra.run.dir={run}", "resume=true", "collector.total_frames=250", "env.reward_scale=0.5",
                        "optim.lr=1e-4", cwd=tmp_path)
    assert more.returncode == 0, more.stderr[-3000:]
    assert "resume: collector.total_frames=250 (was 150)" in more.stdout
    assert "resume: env.reward_scale=0.5 (was 1.0)" in more.stdout
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["resumed_from_frames"], summary["frames"], summary["loss"]) == (150, 250, "td3")
    config = yaml.safe_load((hydra_dir / "config.yaml").read_text())
    assert config["env"]["reward_scale"] == 0.5 and config["network"]["hidden_sizes"] == [32, 32]

    # the run's command line is kept; each resume is in the history
    assert (hydra_dir / "run_overrides.yaml").read_text() == first == (hydra_dir / "overrides.yaml").read_text()
    history = yaml.safe_load((hydra_dir / "resume_history.yaml").read_text())
    assert [h["overrides"] for h in history] == [[], ["collector.total_frames=250", "env.reward_scale=0.5",
                                                      "optim.lr=1e-4"]]
    assert history[1]["applied"]["optim.lr"] == {"from": 0.0003, "to": 0.0001}
    assert history[1]["from_frames"] == 150

    # what would invalidate the checkpoint: refused in one line, exit 2, the run's files untouched
    before = {p.name: p.read_text() for p in hydra_dir.iterdir()}
    refused = run_cc_train(f"hydra.run.dir={run}", "resume=true", "loss=sac", "collector.total_frames=300",
                           cwd=tmp_path)
    assert refused.returncode == 2
    ckpt = run / "checkpoints" / "frames_000000000250"
    assert refused.stderr.splitlines() == [
        f"cc-train: error: resume=true but loss=sac sets loss.name='sac', and {ckpt} was trained with "
        "loss.name='td3'; expected no change to it (on resume only the learning rates, optim.max_grad_norm, "
        "optim.utd_ratio, env.reward_scale, the budget and the collector, eval, logger, checkpoint, health, device, "
        "compile and cudagraphs settings may change; resume=false, or another hydra.run.dir, to start over)."]
    after = {p.name: p.read_text() for p in hydra_dir.iterdir()}
    assert {k: v for k, v in after.items() if k != "hydra.yaml"} == {k: v for k, v in before.items()
                                                                     if k != "hydra.yaml"}
    assert json.loads((run / "summary.json").read_text())["frames"] == 250


@pytest.mark.parametrize("override, key", [("seed=3", "seed"), ("network.hidden_sizes=[64]", "network.hidden_sizes"),
                                           ("replay=prioritized", "replay.name"), ("env=hopper", "env.name"),
                                           ("optim.batch_size=64", "optim.batch_size")])
def test_resume_refuses_what_the_checkpoint_fixes(tmp_path, override, key):
    from omegaconf import OmegaConf

    saved = OmegaConf.to_container(compose_config(FIRST), resolve=True)
    now = compose_config([override, "resume=true"])
    with pytest.raises(ConfigError, match=f"resume=true but {override.replace('[', '.').replace(']', '.')} sets "
                                          f"{key}="):
        resumed_config(saved, now, [override], compose_config([]), tmp_path / "ckpt")


def test_resume_applies_what_may_change_and_repeats_of_the_same_settings(tmp_path):
    from omegaconf import OmegaConf

    saved = OmegaConf.to_container(compose_config(FIRST), resolve=True)
    overrides = [*FIRST, "optim.critic_lr=1e-4", "eval.episodes=2", "device=cpu", "collector.total_frames=300"]
    merged, applied = resumed_config(saved, compose_config(overrides), overrides, compose_config([]), tmp_path)
    assert applied == {"optim.critic_lr": (None, 1e-4), "eval.episodes": (0, 2), "device": ("auto", "cpu"),
                       "collector.total_frames": (150, 300)}
    assert merged.loss.name == "td3" and merged.resume is True and merged.collector.total_frames == 300
    assert is_free("health.q_margin") and not is_free("target_updater.tau") and not is_free("seed")


def test_a_learning_rate_given_on_resume_is_the_one_trained_with(tmp_path):
    from omegaconf import OmegaConf

    from cc_torchrl.trainers.checkpoint import read_state
    from cc_torchrl.trainers.loop import train

    train(compose_config(FIRST), tmp_path)
    saved = OmegaConf.to_container(compose_config(FIRST), resolve=True)
    overrides = ["resume=true", "optim.lr=1e-4", "collector.total_frames=200"]
    merged, _ = resumed_config(saved, compose_config(overrides), overrides, compose_config([]), tmp_path)
    train(merged, tmp_path)
    state = read_state(tmp_path / "checkpoints" / "frames_000000000200")
    assert {g["lr"] for opt in state["update"]["optimizers"].values() for g in opt["param_groups"]} == {1e-4}
