"""Faults from outside the losses end in one line, a checkpoint of the progress and a documented exit status:
an environment that raises (4), a collector worker killed from outside (4), an output directory that cannot be
written (2 before the run, 5 during it).

cc-train runs in this process, but where the collector's workers are what is tested: those run in a process of its
own, whose workers are its children."""

import errno
import json
import os
import re
import signal
import subprocess
import time

import pytest

from cc_torchrl.trainers import checkpoint as checkpoint_module
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, intact_checkpoint, latest_checkpoint, read_state
from cc_torchrl.trainers.faults import OutputError
from cc_torchrl.trainers.loop import train
from tests.cli import alive, cc_train, cc_train_cmd, cc_train_process, cli_env
from tests.conftest import compose_config, tiny
from tests.reliability.envs import EXITS_IN_WORKER, RESET_RAISES, STEP_RAISES

CRASHES = [
    # raises in its 230th step; checkpoints every 100 frames: the one at 200 holds all the progress
    (STEP_RAISES, 100, "CrashingEnv.step()", "simulator lost at step 230", 200),
    # raises at its 8th reset (the end of the episode at frame 250, in the batch of 201-250); checkpoints every
    # 150 frames: frames 151-200 are in none, so a checkpoint of them is written before the exit
    (RESET_RAISES, 150, "CrashingEnv.reset()", "simulator lost at reset 8", 200),
]


@pytest.mark.parametrize("env, every, call, cause, frames", CRASHES, ids=["step", "reset"])
def test_an_environment_that_raises_mid_run_writes_a_checkpoint_and_exits_4(tmp_path, env, every, call, cause,
                                                                           frames):
    run = tmp_path / "run"
    name = f"tests.reliability.envs:{env}"
    result = cc_train(*tiny([f"env.name={name}", "collector.total_frames=400", f"checkpoint.every={every}",
                             "eval.episodes=0"], "td3"), f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 4, result.stderr[-2000:]
    assert "Traceback" not in result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-2000:]
    path = run / CHECKPOINT_DIR / f"frames_{frames:012d}"
    kept = (f"the last checkpoint, {path}, is intact" if frames % every == 0
            else f"a checkpoint of the progress so far was written to {path}")
    assert lines[0] == (f"cc-train: error: env.name={name!r} raised in {call} after frame {frames} (RuntimeError: "
                        f"{cause}); {kept}. Fix the environment, then run again with resume=true to continue.")
    assert intact_checkpoint(run) == (path, []) and read_state(path)["frames"] == frames
    assert not (run / "summary.json").exists()


@pytest.mark.parametrize("collector", ["multi_sync", "async"])
def test_an_environment_that_raises_in_a_collector_worker_is_named_in_one_line(tmp_path, collector):
    """collector=multi_sync or async: the worker records the call and ends quietly; the main process names it."""
    run = tmp_path / "run"
    name = f"tests.reliability.envs:{STEP_RAISES}"
    result = cc_train_process(*tiny([f"env.name={name}", f"collector={collector}", "collector.num_workers=1",
                                     "collector.total_frames=1000", "checkpoint.every=100", "eval.episodes=0"], "td3"),
                              f"hydra.run.dir={run}", cwd=tmp_path, timeout=180)
    assert result.returncode == 4, result.stderr[-2000:]
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stdout + result.stderr, result.stderr[-2000:]
    assert lines[0].startswith(f"cc-train: error: env.name={name!r} raised in CrashingEnv.step() after frame ")
    assert "(RuntimeError: simulator lost at step 230)" in lines[0]
    frames = int(lines[0].split(" after frame ")[1].split()[0])
    assert read_state(intact_checkpoint(run)[0])["frames"] == frames


@pytest.mark.parametrize("collector", ["multi_sync", "async"])
def test_a_killed_collector_worker_is_detected_within_seconds(tmp_path, collector):
    run = tmp_path / "run"
    args = [*tiny([f"collector={collector}", "collector.num_workers=2", "collector.total_frames=100000",
                   "checkpoint.every=200", "eval.episodes=0"], "td3"), f"hydra.run.dir={run}"]
    proc = subprocess.Popen(cc_train_cmd(*args), cwd=tmp_path, env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while latest_checkpoint(run) is None:
        assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    workers = [int(pid) for pid in children]
    assert len(workers) >= 2, children
    victim = workers[-1]
    os.kill(victim, signal.SIGKILL)  # what the out-of-memory killer does
    killed = time.monotonic()
    out, err = proc.communicate(timeout=60)
    assert time.monotonic() - killed < 15, "the dead worker was not noticed within seconds"
    assert proc.returncode == 4, err[-3000:]
    assert "Traceback" not in out + err
    lines = [line for line in err.splitlines() if line.startswith("cc-train")]
    assert len(lines) == 1, err[-3000:]
    found = re.fullmatch(rf"cc-train: error: collector worker (\d) of 2 \(pid {victim}\) was killed by SIGKILL after "
                         r"frame (\d+) \(the out-of-memory killer, or an environment that crashed its process\); "
                         r"(?:a checkpoint of the progress so far was written to (\S+?)|the last checkpoint, (\S+), is "
                         r"intact)\. Run again with resume=true to continue\.", lines[0])
    assert found, lines[0]
    frame, path = int(found.group(2)), found.group(3) or found.group(4)
    assert path == str(latest_checkpoint(run)) and read_state(path)["frames"] == frame
    assert intact_checkpoint(run)[1] == []
    time.sleep(1)
    for pid in workers:  # no worker is left behind
        assert not alive(pid), f"worker {pid} is still running"


def test_a_worker_that_dies_while_the_collector_starts_on_resume_is_one_line_and_exit_4(tmp_path):
    """TorchRL raises ``Worker 0 failed to initialize and closed the connection`` when a worker ends before it
    reports ready: on a resume with collector=async, it is the dead-worker line, and the checkpoint stays intact."""
    run = tmp_path / "run"
    name = f"tests.reliability.envs:{EXITS_IN_WORKER}"
    common = [f"env.name={name}", "checkpoint.every=100", "eval.episodes=0"]
    first = cc_train(*tiny([*common, "collector.total_frames=200"], "td3"), f"hydra.run.dir={run}", cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    path = run / CHECKPOINT_DIR / f"frames_{200:012d}"
    result = cc_train_process(*tiny([*common, "collector=async", "collector.num_workers=2",
                                     "collector.total_frames=300", "resume=true"], "td3"),
                              f"hydra.run.dir={run}", cwd=tmp_path, timeout=180)
    assert result.returncode == 4, result.stderr[-3000:]
    assert "Traceback" not in result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr[-3000:]
    assert re.fullmatch(rf"cc-train: error: collector worker 1 of 2 \(pid \d+\) exited with status 1 after frame 200 "
                        r"\(the out-of-memory killer, or an environment that crashed its process\); the last "
                        rf"checkpoint, {re.escape(str(path))}, is intact\. Run again with resume=true to continue\.",
                        lines[0]), lines[0]
    assert intact_checkpoint(run) == (path, []) and read_state(path)["frames"] == 200


def test_an_output_directory_that_cannot_be_created_is_one_line_and_exit_2(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    result = cc_train(*tiny(), f"hydra.run.dir={blocker / 'run'}", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"cc-train: error: hydra.run.dir='{blocker / 'run'}' is not writable (NotADirectoryError: Not a directory); "
        "expected a directory cc-train can create and write to."]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_disk_at_the_end_is_one_line_and_keeps_the_checkpoints(tmp_path):
    """summary.json's temporary file on /dev/full: every write to it fails with ENOSPC, as on a full disk."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json.tmp").symlink_to("/dev/full")
    result = cc_train(*tiny(["collector.total_frames=150", "eval.episodes=0"], "td3"), f"hydra.run.dir={run}",
                      cwd=tmp_path)
    assert result.returncode == 5, result.stderr[-2000:]
    path = run / CHECKPOINT_DIR / "frames_000000000150"
    assert result.stderr.splitlines() == [
        f"cc-train: error: could not write summary.json: No space left on device; everything written before is kept "
        f"and the last checkpoint, {path}, is intact. Free space or choose another hydra.run.dir, then run again "
        "with resume=true to continue from the checkpoint."]
    assert intact_checkpoint(run) == (path, []) and not (run / "summary.json").exists()


def test_a_checkpoint_that_cannot_be_written_leaves_the_earlier_ones(tmp_path, monkeypatch):
    real_save = checkpoint_module.torch.save
    calls = []

    def full_disk(obj, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            real_save(obj, path, *args, **kwargs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real_save(obj, path, *args, **kwargs)

    monkeypatch.setattr(checkpoint_module.torch, "save", full_disk)
    with pytest.raises(OutputError) as caught:
        train(compose_config(tiny(["eval.episodes=0", "checkpoint.every=100"], "td3")), tmp_path)
    first = tmp_path / CHECKPOINT_DIR / "frames_000000000100"
    assert str(caught.value).startswith(f"could not write a checkpoint ({tmp_path / CHECKPOINT_DIR}/.tmp_frames_"
                                        f"000000000200/state.pt): No space left on device; everything written before "
                                        f"is kept and the last checkpoint, {first}, is intact.")
    assert sorted(p.name for p in (tmp_path / CHECKPOINT_DIR).iterdir()) == [first.name], "a partial folder is left"
    assert intact_checkpoint(tmp_path) == (first, [])
    monkeypatch.setattr(checkpoint_module.torch, "save", real_save)
    summary = train(compose_config(tiny(["eval.episodes=0", "checkpoint.every=100", "resume=true"], "td3")), tmp_path)
    assert (summary["resumed_from_frames"], summary["frames"]) == (100, 300)
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == 300
