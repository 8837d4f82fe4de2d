"""``resume=true``: a stopped or finished run continues from its newest intact checkpoint, with the run's own
config; the overrides given now are applied where a resume may change them and refused (exit 2, one line) where
they would invalidate the checkpoint; the run's command line is kept in its directory; a damaged checkpoint is
skipped for the newest intact one, and a resume with none intact, or none at all, is refused.

(A resume after SIGKILL, a crash, a full disk or non-finite data: with those faults, in ``tests/reliability``.)"""

import hashlib
import json
import os

import pytest
import torch
import yaml

from cc_torchrl.configs import ConfigError
from cc_torchrl.trainers.checkpoint import (CHECKPOINT_DIR, CheckpointDamaged, latest_checkpoint, read_state,
                                            verify_checkpoint)
from cc_torchrl.trainers.loop import train
from cc_torchrl.configs.resume_keys import is_free
from cc_torchrl.trainers.resume import resumed_config
from tests.cli import cc_train
from tests.conftest import compose_config, tiny
from tests.trainers.test_train import check_run

FIRST = tiny(["collector.total_frames=150", "eval.episodes=0", "checkpoint.every=0"], "td3")


def test_resume_keeps_the_run_and_applies_what_may_change(tmp_path):
    run = tmp_path / "run"
    assert cc_train(*FIRST, f"hydra.run.dir={run}", cwd=tmp_path).returncode == 0
    hydra_dir = run / ".hydra"
    first = (hydra_dir / "overrides.yaml").read_text()

    # nothing given: the run's own budget (150), not the default environment's 8,000 frames
    same = cc_train(f"hydra.run.dir={run}", "resume=true", cwd=tmp_path)
    assert same.returncode == 0, same.stderr[-3000:]
    assert json.loads((run / "summary.json").read_text())["frames"] == 150
    assert "nothing to train (set a larger collector.total_frames to train on)" in same.stdout
    assert yaml.safe_load((hydra_dir / "config.yaml").read_text())["loss"]["name"] == "td3"

    more = cc_train(f"hydra.run.dir={run}", "resume=true", "collector.total_frames=250", "env.reward_scale=0.5",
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
    refused = cc_train(f"hydra.run.dir={run}", "resume=true", "loss=sac", "collector.total_frames=300",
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

    train(compose_config(FIRST), tmp_path)
    saved = OmegaConf.to_container(compose_config(FIRST), resolve=True)
    overrides = ["resume=true", "optim.lr=1e-4", "collector.total_frames=200"]
    merged, _ = resumed_config(saved, compose_config(overrides), overrides, compose_config([]), tmp_path)
    train(merged, tmp_path)
    state = read_state(tmp_path / "checkpoints" / "frames_000000000200")
    assert {g["lr"] for opt in state["update"]["optimizers"].values() for g in opt["param_groups"]} == {1e-4}


# -- continuing a run -------------------------------------------------------------------------------


def test_resume_continues_a_stopped_run(tmp_path):
    first = compose_config(tiny(["collector.total_frames=150"]))
    train(first, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == 150
    resumed = compose_config(tiny(["resume=true"]))
    train(resumed, tmp_path)
    summary = check_run(tmp_path, "sac", frames=300, resumed_from=150)
    # every segment is accounted for: total wall time and frames/s over both
    segments = summary["segments"]
    assert [(s["from_frames"], s["to_frames"]) for s in segments] == [(0, 150), (150, 300)]
    wall = sum(s["wall_time_s"] for s in segments)
    assert summary["wall_time_s"] == pytest.approx(wall, abs=1e-3) and wall > segments[1]["wall_time_s"] > 0
    assert summary["fps"] == pytest.approx(300 / wall, rel=1e-3)
    assert segments[1]["fps"] == pytest.approx(150 / segments[1]["wall_time_s"], rel=1e-2)
    # and so is every step's time: the summary's is the sum of the segments'
    for phase, seconds in summary["phase_seconds"].items():
        assert seconds == pytest.approx(sum(s["phase_seconds"].get(phase, 0) for s in segments), abs=2e-3)
    assert all(s["phase_seconds"]["update"] > 0 for s in segments)


def test_resume_with_a_memmap_buffer_outlives_the_checkpoint_it_came_from(tmp_path):
    """The memory-mapped scratch files of the first run are replaced, and the resumed buffer is a
    copy: keep=1 deletes the checkpoint it was loaded from while the run goes on."""
    overrides = ["replay.storage=memmap", "eval.episodes=0", "checkpoint.keep=1", "checkpoint.every=50"]
    train(compose_config(tiny(["collector.total_frames=150", *overrides], "td3")), tmp_path)
    summary = train(compose_config(tiny(["resume=true", *overrides], "td3")), tmp_path)
    assert (summary["frames"], summary["resumed_from_frames"]) == (300, 150)
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["frames_000000000300"]


def names(run):
    return sorted(p.name for p in (run / CHECKPOINT_DIR).iterdir())


def tiny_run(tmp_path, *overrides, loss="td3"):
    run = tmp_path / "run"
    args = [*tiny(["eval.episodes=0", *overrides], loss), f"hydra.run.dir={run}"]
    return run, args


def test_a_final_checkpoint_unless_turned_off_and_a_finished_run_extends(tmp_path):
    run, args = tiny_run(tmp_path, "checkpoint.every=0")
    assert cc_train(*args, "collector.total_frames=150", cwd=tmp_path).returncode == 0
    assert names(run) == ["frames_000000000150"]
    verify_checkpoint(run / CHECKPOINT_DIR / "frames_000000000150")
    result = cc_train(*args, "collector.total_frames=250", "resume=true", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["resumed_from_frames"], summary["frames"]) == (150, 250)
    assert [(s["from_frames"], s["to_frames"]) for s in summary["segments"]] == [(0, 150), (150, 250)]
    off = tmp_path / "off"
    train(compose_config(tiny(["collector.total_frames=150", "eval.episodes=0", "checkpoint.every=0",
                               "checkpoint.final=false"], "td3")), off)
    assert not (off / CHECKPOINT_DIR).exists()


# -- refused ----------------------------------------------------------------------------------------


def test_resume_without_a_checkpoint_is_one_line_and_exit_2(tmp_path):
    """Nothing to resume from: train() refuses it (ConfigError), before anything is written."""
    run = tmp_path / "run"
    result = cc_train(*tiny(["resume=true"]), f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"cc-train: error: resume=true but {run}/checkpoints holds no checkpoint to resume from; expected the "
        "hydra.run.dir of a run that wrote one (or resume=false)."]
    assert "Traceback" not in result.stdout + result.stderr
    assert not (run / "summary.json").exists() and not (run / "checkpoints").exists()
    assert not (run / "logs").exists()


def test_resume_with_other_model_settings_is_refused(tmp_path):
    train(compose_config(tiny(["collector.total_frames=150", "eval.episodes=0"], "td3")), tmp_path)
    before = names(tmp_path), (tmp_path / "summary.json").read_text()
    with pytest.raises(ConfigError) as caught:
        train(compose_config(tiny(["resume=true", "optim.batch_size=64"], "td3")), tmp_path)
    assert str(caught.value) == (
        f"resume=true with optim.batch_size=64, but {tmp_path / CHECKPOINT_DIR / 'frames_000000000150'} was trained "
        "with optim.batch_size=32; expected the same value (on resume only the learning rates, optim.max_grad_norm, "
        "optim.utd_ratio, env.reward_scale, the budget and the collector, eval, logger, checkpoint, health, device, "
        "compile and cudagraphs settings may change).")
    assert (names(tmp_path), (tmp_path / "summary.json").read_text()) == before


def test_a_resume_that_would_overshoot_total_frames_is_refused(tmp_path):
    run, args = tiny_run(tmp_path, "checkpoint.every=0")
    assert cc_train(*args, "collector.total_frames=150", cwd=tmp_path).returncode == 0
    result = cc_train(*args, "collector.total_frames=300", "collector.frames_per_batch=100", "resume=true",
                      cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines()[-1] == (
        "cc-train: error: collector.total_frames=300 leaves 150 frames after the checkpoint's 150, which "
        "collector.frames_per_batch=100 does not divide; expected a budget of 150 plus a multiple of 100.")


# -- damaged checkpoints ----------------------------------------------------------------------------


def corrupt(path, how):
    if how == "truncated":
        with open(path, "r+b") as f:
            f.truncate(path.stat().st_size // 2)
    else:  # same size, other bytes
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))


@pytest.mark.parametrize("victim, how", [("state.pt", "truncated"), ("replay/data/transitions/observation.memmap",
                                                                          "truncated"),
                                          ("replay/data/transitions/next/reward.memmap", "flipped")])
def test_resume_falls_back_to_the_newest_intact_checkpoint(tmp_path, victim, how):
    run, args = tiny_run(tmp_path, "collector.total_frames=300", "checkpoint.every=100")
    args = [a for a in args if not a.startswith("collector.total_frames")]
    first = cc_train(*args, "collector.total_frames=300", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert names(run) == ["frames_000000000200", "frames_000000000300"]
    newest = run / CHECKPOINT_DIR / "frames_000000000300"
    corrupt(newest / victim, how)
    result = cc_train(*args, "collector.total_frames=400", "resume=true", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    warnings = [line for line in (result.stdout + result.stderr).splitlines() if "is damaged" in line]
    assert len(warnings) == 1 and victim in warnings[0], warnings
    assert warnings[0].endswith(f"falling back to the older {run / CHECKPOINT_DIR / 'frames_000000000200'}")
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["resumed_from_frames"], summary["frames"]) == (200, 400)


def test_resume_refuses_when_no_checkpoint_is_intact(tmp_path):
    run, args = tiny_run(tmp_path, "collector.total_frames=150", "checkpoint.every=0", "checkpoint.keep=1")
    assert cc_train(*args, cwd=tmp_path).returncode == 0
    expected = json.loads((latest_checkpoint(run) / "manifest.json").read_text())["files"]["replay/replay.json"]
    corrupt(latest_checkpoint(run) / "replay" / "replay.json", "truncated")
    before = (run / "summary.json").read_text()
    result = cc_train(*args, "resume=true", cwd=tmp_path)
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train")]
    assert lines == [f"cc-train: error: resume=true but no checkpoint in {run / CHECKPOINT_DIR} is intact (the "
                     f"newest, frames_000000000150: replay/replay.json is {expected['bytes'] // 2} bytes, expected "
                     f"{expected['bytes']}); "
                     "expected a checkpoint that matches its manifest (or resume=false to start over)."]
    assert "Traceback" not in result.stdout + result.stderr
    assert (run / "summary.json").read_text() == before


class _Payload:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_state_file_runs_nothing(tmp_path):
    """A state.pt that would run a command when unpickled, with a manifest that matches it: refused, not run."""
    run, args = tiny_run(tmp_path, "collector.total_frames=150", "checkpoint.every=0")
    assert cc_train(*args, cwd=tmp_path).returncode == 0
    path = latest_checkpoint(run)
    marker = tmp_path / "pwned"
    payload = _Payload()
    payload.marker = marker
    torch.save({"frames": 150, "x": payload}, path / "state.pt")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"]["state.pt"] = {"bytes": (path / "state.pt").stat().st_size,
                                     "sha256": hashlib.sha256((path / "state.pt").read_bytes()).hexdigest()}
    (path / "manifest.json").write_text(json.dumps(manifest))
    result = cc_train(*args, "resume=true", cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train")]
    assert len(lines) == 1 and lines[0].startswith(
        f"cc-train: error: resume=true but {path} cannot be read (state.pt does not load as plain tensors and values")
    assert not marker.exists(), "the crafted state file ran a command"
    with pytest.raises(CheckpointDamaged):
        read_state(path)
