"""Checkpoints are atomic and complete; SIGKILL then resume=true loses nothing beyond the last one; SIGTERM and
SIGINT write a final checkpoint and exit cleanly, between updates. (Resuming, damaged checkpoints included:
``tests/test_resume.py``.)

The signals reach cc-train in a process of its own; the resume after SIGKILL runs in this one."""

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.trainers.checkpoint import (CHECKPOINT_DIR, latest_checkpoint, load_checkpoint, read_state,
                                            save_checkpoint)
from cc_torchrl.trainers.loop import train
from cc_torchrl.trainers.signals import StopSignals, keep_stop_handlers
from tests.cli import alive, cc_train, cc_train_cmd, cli_env
from tests.conftest import compose_config, tiny


def buffer_with(n):
    rb = make_replay_buffer("prioritized", size=1000, batch_size=4)
    rb.extend(TensorDict({"x": torch.arange(float(n))}, [n]))
    return rb


def names(run):
    return sorted(p.name for p in (run / CHECKPOINT_DIR).iterdir())


def test_a_save_killed_half_way_leaves_the_previous_checkpoint(tmp_path):
    save_checkpoint(tmp_path, 100, {"frames": 100}, buffer_with(100))
    save_checkpoint(tmp_path, 200, {"frames": 200}, buffer_with(200))
    root = tmp_path / CHECKPOINT_DIR
    # killed while writing frames 300: a partial temporary folder
    (root / ".tmp_frames_000000000300").mkdir()
    (root / ".tmp_frames_000000000300" / "state.pt").write_bytes(b"\x80partial")
    assert latest_checkpoint(tmp_path) == root / "frames_000000000200"
    # killed while replacing frames 200 by a newer save of the same frame count: the complete
    # one was moved aside and the new one not yet renamed into place
    (root / "frames_000000000200").rename(root / ".old_frames_000000000200")
    assert latest_checkpoint(tmp_path) == root / ".old_frames_000000000200"
    rb = make_replay_buffer("prioritized", size=1000, batch_size=4)
    assert load_checkpoint(latest_checkpoint(tmp_path), rb)["frames"] == 200 and len(rb) == 200
    # the next save tidies up: the displaced checkpoint is back, the partial one gone, keep=2
    save_checkpoint(tmp_path, 300, {"frames": 300}, buffer_with(300))
    assert names(tmp_path) == ["frames_000000000200", "frames_000000000300"]


CHILD = """
import sys, torch
from tensordict import TensorDict
from cc_torchrl.data import make_replay_buffer
from cc_torchrl.trainers.checkpoint import save_checkpoint
rb = make_replay_buffer("prioritized", size=100_000, batch_size=4)
frames = 0
while True:
    frames += 5000
    rb.extend(TensorDict({"x": torch.randn(5000, 64)}, [5000]))
    save_checkpoint(sys.argv[1], frames, {"frames": frames, "w": torch.randn(256, 256)}, rb, keep=2)
    print("saved", frames, flush=True)
"""


@pytest.mark.parametrize("delay", [1.3, 2.1])
def test_sigkill_at_any_moment_of_a_save_leaves_a_complete_checkpoint(tmp_path, delay):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], env=cli_env(), stdout=subprocess.PIPE,
                            text=True)
    while not (first := proc.stdout.readline()).startswith("saved"):  # the first save is complete
        assert first, "the child ended"
    time.sleep(delay)
    proc.kill()
    out, _ = proc.communicate()
    done = [int(line.split()[1]) for line in [first, *out.splitlines()] if line.startswith("saved")]
    path = latest_checkpoint(tmp_path)
    rb = make_replay_buffer("prioritized", size=100_000, batch_size=4)
    state = load_checkpoint(path, rb)
    assert state["frames"] >= done[-1], "a checkpoint reported complete was lost"
    assert len(rb) == min(state["frames"], 100_000) and rb.sample()["x"].shape == (4, 64)


def wait_for_checkpoint(run, proc, timeout=90):
    deadline = time.monotonic() + timeout
    while latest_checkpoint(run) is None:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "cc-train ended early"
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    return latest_checkpoint(run)


def test_sigkill_then_resume_loses_nothing_beyond_the_last_checkpoint(tmp_path):
    run = tmp_path / "run"
    args = [*tiny(["collector.total_frames=600", "checkpoint.every=100", "eval.episodes=0"], "td3"),
            f"hydra.run.dir={run}"]
    proc = subprocess.Popen(cc_train_cmd(*args), cwd=tmp_path, env=cli_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    wait_for_checkpoint(run, proc)
    proc.kill()
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "summary.json").exists()
    last = latest_checkpoint(run)
    state = read_state(last)
    frames = state["frames"]
    rb = make_replay_buffer(size=1000, batch_size=32)
    load_checkpoint(last, rb)
    assert len(rb) == frames, "the replay buffer is not all in the checkpoint"
    assert state["update"]["num_updates"] == max(frames - 100, 0), "one update per frame after the warm-up"

    result = cc_train(*args, "resume=true", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["resumed_from_frames"] == frames and summary["frames"] == 600
    assert read_state(latest_checkpoint(run))["update"]["num_updates"] == 500
    for csv in (run / "logs").rglob("*.csv"):  # rows logged after the checkpoint were dropped, not repeated
        steps = [int(line.split(",")[0]) for line in csv.read_text().splitlines()]
        assert steps == sorted(set(steps)), f"{csv.name} repeats steps: {steps}"


NEEDS_RAY = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="collector=ray needs the ray extra")
STOPS = [
    (signal.SIGTERM, 0, "sync", False),  # what a scheduler sends: the main process only
    (signal.SIGINT, 130, "sync", True),  # what Ctrl-C sends: the whole process group
    (signal.SIGINT, 130, "multi_sync", True),  # ... the environment workers included
    (signal.SIGINT, 130, "async", True),  # ... workers that collect while the learner updates
    (signal.SIGTERM, 0, "async", False),
    # Ray actors (the run's own local Ray instance, which it stops)
    pytest.param(signal.SIGINT, 130, "ray", True, marks=NEEDS_RAY),
    pytest.param(signal.SIGTERM, 0, "ray", False, marks=NEEDS_RAY),
]


#: ``cc-train <args>`` (its main()) with a thread that reads the kernel's SIGTERM action (sigaction(2): Python's
#: ``signal.getsignal`` knows only what Python installed) from main()'s handlers on to the process's end, and says
#: at exit if it was ever the default action: a library that took SIGTERM over (Ray's C++ core did, as Ray
#: started and as it shut down, and a SIGTERM then killed the run with -15)
WATCHED_CC_TRAIN = """
import atexit, ctypes, sys, threading, time
libc = ctypes.CDLL(None)
def action():
    buffer = ctypes.create_string_buffer(512)  # a struct sigaction, whose first field is the handler
    libc.sigaction(15, None, buffer)
    return ctypes.c_void_p.from_buffer(buffer).value or 0
seen = {"installed": False, "default": 0}
def watch():
    while True:
        if action():
            seen["installed"] = True
        elif seen["installed"]:
            seen["default"] += 1
        time.sleep(0.002)
threading.Thread(target=watch, daemon=True).start()
from cc_torchrl.train import main
atexit.register(lambda: seen["default"] and print(f"watch: SIGTERM at the default action {seen['default']} times",
                                                  file=sys.stderr))
main()
"""


@pytest.mark.parametrize("sig, status, collector, group", STOPS,
                         ids=["SIGTERM", "SIGINT", "SIGINT-multi_sync", "SIGINT-async", "SIGTERM-async", "SIGINT-ray",
                              "SIGTERM-ray"])
def test_sigterm_and_sigint_write_a_final_checkpoint_and_exit_cleanly(tmp_path, sig, status, collector, group):
    run = tmp_path / "run"
    args = [*tiny([f"collector={collector}", "collector.total_frames=3000", "checkpoint.every=200",
                   "eval.episodes=0"], "td3"), f"hydra.run.dir={run}"]
    proc = subprocess.Popen([sys.executable, "-c", WATCHED_CC_TRAIN, *args], cwd=tmp_path, env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    wait_for_checkpoint(run, proc)
    (os.killpg if group else os.kill)(proc.pid, sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err[-3000:]
    assert "Traceback" not in out + err
    assert "watch: SIGTERM at the default action" not in err, err[-3000:]
    lines = [line for line in err.splitlines() if line.startswith("cc-train")]
    assert len(lines) == 1, err[-3000:]
    if collector == "sync":  # (torchrl's workers warn about a future default of theirs)
        assert err.splitlines() == lines
    found = re.fullmatch(rf"cc-train: stopped by {sig.name} at frame (\d+); checkpoint written to (\S+); run again "
                         r"with resume=true \(and the same hydra.run.dir\) to continue\.", lines[0])
    assert found, lines[0]
    frame, path = int(found.group(1)), Path(found.group(2))
    assert 200 <= frame < 3000
    assert latest_checkpoint(run) == path and read_state(path)["frames"] == frame
    assert not (run / "summary.json").exists(), "an interrupted run is not a finished one"


def test_a_sigterm_while_cc_train_imports_its_command_line_stops_the_run_at_frame_0(tmp_path):
    """main() installs the handlers before it imports Hydra, the schemas and the pipeline (about 0.15 s; before,
    a signal then killed the process with -15 and nothing written): the signal stops the run at its first check,
    with a checkpoint of frame 0."""
    run = tmp_path / "run"
    args = [*tiny(["collector.total_frames=150", "eval.episodes=0"], "td3"), f"hydra.run.dir={run}"]
    code = ("import builtins, os, signal, sys\n"
            "from cc_torchrl.train import main\n"
            "real_import = builtins.__import__\n"
            "def signalling_import(name, *args, **kwargs):\n"  # the signal as main() imports the command line
            "    if name == 'cc_torchrl.hydra_app':\n"
            "        os.kill(os.getpid(), signal.SIGTERM)\n"
            "    return real_import(name, *args, **kwargs)\n"
            "builtins.__import__ = signalling_import\n"
            f"sys.argv = ['cc-train', *{args!r}]\n"
            "main()\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=cli_env(), capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert re.search(r"cc-train: stopped by SIGTERM at frame 0; checkpoint written to (\S+);", result.stderr), \
        result.stderr[-3000:]
    assert read_state(latest_checkpoint(run))["frames"] == 0 and not (run / "summary.json").exists()


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 0), (signal.SIGINT, 130), (signal.SIGTERM, 2)])
def test_a_signal_after_the_command_is_over_ends_the_process_with_the_command_s_status(sig, status):
    """The interpreter's clean-up after a run takes a second or two; a signal then (a scheduler's, as the run
    finishes) ends the process at once with the status cc-train decided, not by the signal's default action."""
    code = ("import os, signal, time\n"
            "from cc_torchrl.trainers.signals import exit_on_signal\n"
            f"exit_on_signal({status})\n"
            "print('the run is done', end='')\n"  # to a pipe, buffered: written out by the handler
            f"os.kill(os.getpid(), signal.{sig.name})\n"
            "time.sleep(30)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == status, result.stderr[-2000:]
    assert result.stdout == "the run is done"


def test_a_signal_in_the_interpreter_s_last_tear_down_leaves_the_command_s_status():
    """After the exit handlers Python puts back the default action of each signal it handled; a SIGTERM while
    the modules are torn down then ended a finished command with -15 (status 143 here before the fix)."""
    code = ("import os, signal, time\n"
            "from cc_torchrl.trainers.signals import exit_on_signal\n"
            "class SignalInTearDown:\n"  # a module global's finalizer: runs after the exit handlers
            "    def __del__(self):\n"
            "        os.kill(os.getpid(), signal.SIGTERM)\n"
            "        time.sleep(0.2)\n"
            "keep = SignalInTearDown()\n"
            "exit_on_signal(0)\n"
            "print('the run is done', end='')\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, (result.returncode, result.stderr[-2000:])
    assert result.stdout == "the run is done"


def test_a_signal_while_a_later_exit_handler_waits_still_ends_the_process_with_the_command_s_status():
    """The tear-down's SIGTERM is ignored only after the last exit handler: one that waits (multiprocessing's
    join of a worker that does not exit) still ends at once on SIGTERM, with the command's status."""
    code = ("import multiprocessing, time\n"
            "from cc_torchrl.trainers.signals import exit_on_signal\n"
            "worker = multiprocessing.get_context('fork').Process(target=time.sleep, args=(60,))\n"
            "worker.start()\n"  # not a daemon: multiprocessing's exit handler joins it
            "exit_on_signal(0)\n"
            "print(worker.pid, flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    worker = int(proc.stdout.readline())
    try:
        time.sleep(1.0)  # in the exit handler's join by now
        assert proc.poll() is None, "the exit handler should be waiting for the worker"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0, proc.stderr.read()[-2000:]
    finally:
        os.kill(worker, signal.SIGKILL)
        proc.kill()
        proc.communicate()


def test_a_library_starting_inside_keep_stop_handlers_leaves_sigterm_and_sigint_to_the_run():
    """What ray.init does as it starts: its signal.signal calls for SIGTERM and SIGINT install nothing (and return
    the run's handler), other signals pass through, and a handler set by another path (a reference to
    signal.signal taken before) is replaced by the run's on leaving."""
    bound = signal.signal  # a library's own reference, taken at its import
    with StopSignals() as stop:
        with keep_stop_handlers():
            assert signal.signal(signal.SIGINT, signal.SIG_IGN) == stop._handle
            assert signal.getsignal(signal.SIGINT) == stop._handle
            usr1 = signal.signal(signal.SIGUSR1, signal.SIG_IGN)
            assert signal.getsignal(signal.SIGUSR1) == signal.SIG_IGN
            bound(signal.SIGTERM, signal.SIG_DFL)
        assert signal.signal is bound
        assert signal.getsignal(signal.SIGTERM) == stop._handle and signal.getsignal(signal.SIGINT) == stop._handle
        signal.signal(signal.SIGUSR1, usr1)


def test_a_console_script_ends_as_python_would_less_the_tear_down(tmp_path):
    """end_after: the status is main()'s; what Python's exit does first still happens, in its order (an executor's
    pending task, a thread that is not a daemon, the exit handlers, the console's buffer); the tear-down of the
    modules after them does not (an object that prints as it is torn down stays silent)."""
    code = ("import atexit, concurrent.futures, sys, threading, time\n"
            "from cc_torchrl.trainers.signals import end_after\n"
            "class TornDown:\n"
            "    def __del__(self): print('torn down', flush=True)\n"
            "kept = TornDown()\n"
            "def main():\n"
            "    pool = concurrent.futures.ThreadPoolExecutor(1)\n"
            "    pool.submit(lambda: (time.sleep(0.3), open(sys.argv[1] + '/task', 'w').write('done')))\n"
            "    threading.Thread(target=lambda: (time.sleep(0.3), print('thread joined'))).start()\n"
            "    atexit.register(print, 'exit handler ran')\n"
            "    print('buffered', end='')\n"
            "    sys.exit(int(sys.argv[2]) if sys.argv[2].isdigit() else sys.argv[2])\n"
            "end_after(main)\n")
    for status, expected in (("3", 3), ("0", 0), ("a message", 1)):
        result = subprocess.run([sys.executable, "-c", code, str(tmp_path), status], capture_output=True, text=True,
                                timeout=60)
        assert result.returncode == expected, result.stderr[-2000:]
        assert result.stdout == "bufferedthread joined\nexit handler ran\n"
        assert (tmp_path / "task").read_text() == "done"
        assert result.stderr == ("a message\n" if expected == 1 else "")


def test_the_console_scripts_end_without_the_tear_down():
    """cc-train and cc-eval are end_after(main); ``python -m cc_torchrl.train`` too."""
    from importlib.metadata import entry_points

    scripts = {ep.name: ep.value for ep in entry_points(group="console_scripts") if ep.name.startswith("cc-")}
    assert scripts["cc-train"] == "cc_torchrl.train:command"
    assert scripts["cc-eval"] == "cc_torchrl.eval:command"
    result = subprocess.run([sys.executable, "-c", "import atexit, runpy, sys\n"
                             "class TornDown:\n"
                             "    def __del__(self): print('torn down', flush=True)\n"
                             "sys.modules['kept'] = TornDown()\n"
                             "sys.argv = ['cc-train', '--help']\n"
                             "runpy.run_module('cc_torchrl.train', run_name='__main__')\n"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "cc-train" in result.stdout and "torn down" not in result.stdout


def test_a_second_signal_ends_the_process_at_once_with_128_plus_its_number():
    """... and kills what it started, and what those started (a local Ray instance's agents, children of its
    raylet, outlived a forced exit before: the grandchild here)."""
    code = ("import signal, subprocess, sys, time\n"
            "from cc_torchrl.trainers.signals import StopSignals\n"
            "child = subprocess.Popen(['sh', '-c', 'sleep 60 & echo $!; wait'], stdout=subprocess.PIPE, text=True)\n"
            "print(child.pid, child.stdout.readline().strip(), file=sys.stderr, flush=True)\n"
            "print('progress so far', end='')\n"
            "StopSignals.force(signal.SIGTERM)\n"
            "time.sleep(30)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 128 + signal.SIGTERM, result.stderr[-2000:]
    assert result.stdout == "progress so far"
    started, said = result.stderr.split("\n", 1)
    assert said.startswith("cc-train: second signal (SIGTERM): exiting now, without waiting;")
    time.sleep(0.2)  # the killed child and grandchild, reparented, are reaped
    for pid in map(int, started.split()):
        assert not alive(pid), f"process {pid}, started by the forced process, outlived it"


def test_a_checkpoint_holds_the_transitions_not_the_capacity(tmp_path):
    sizes = {}
    for capacity in (1000, 1_000_000):
        run = tmp_path / str(capacity)
        train(compose_config(tiny(["collector.total_frames=150", "eval.episodes=0", f"replay.size={capacity}"],
                                  "td3")), run)
        replay = latest_checkpoint(run) / "replay"
        sizes[capacity] = sum(p.stat().st_size for p in replay.rglob("*") if p.is_file())
    # the same but for the digits of the capacity in replay.json; ~50 bytes per Pendulum transition
    assert abs(sizes[1_000_000] - sizes[1000]) < 10 and sizes[1000] < 150 * 100, sizes


def test_sigterm_is_seen_between_updates(tmp_path):
    """2,000 updates per 50-frame batch (utd_ratio=40): SIGTERM mid-batch stops within the batch's updates."""
    run = tmp_path / "run"
    args = [*tiny(["collector.total_frames=3000", "checkpoint.every=50", "collector.init_random_frames=0",
                   "optim.utd_ratio=40", "eval.episodes=0", "network.hidden_sizes=[8]"], "td3"),
            f"hydra.run.dir={run}"]
    proc = subprocess.Popen(cc_train_cmd(*args), cwd=tmp_path, env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    wait_for_checkpoint(run, proc, timeout=300)  # the first batch's updates are done
    time.sleep(0.5)  # well inside the second batch's 2,000 updates (a few seconds of them)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-2000:]
    assert time.monotonic() - sent < 10, "SIGTERM waited for the batch's updates"
    state = read_state(latest_checkpoint(run))
    assert state["frames"] == 100 and 2000 < state["update"]["num_updates"] < 4000
    assert state["update"]["num_updates"] + state["credit"] == pytest.approx(4000), "updates owed are kept"
