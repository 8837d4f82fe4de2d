"""Signals under every collector: SIGTERM at random moments of a run, and what the run does.

For each collector setting, ``cc-train`` starts a tiny TD3 run on Pendulum-v1 (in a session of
its own) and receives SIGTERM at a moment drawn uniformly from ``[0, --horizon]`` seconds after
its start: during the imports, the set-up, the workers' start, collection, updates, evaluations,
checkpoints, its final evaluation or its shutdown. Each trial records whether cc-train's handler was in
as the signal was sent (a signal in the interpreter's own start, before any of cc-train runs, has its
default action), the exit status,
the seconds from the signal to the exit, the stop line, the checkpoints, and the processes of the
run's session left behind; then ``resume=true`` must finish the run at exactly
``collector.total_frames``. Run from the repository root (minutes per collector)::

    python -m benchmarks.signal_stress                              # every collector, 20 moments each
    python -m benchmarks.signal_stress --collectors async --moments 20 --markdown stress.md
    python -m benchmarks.signal_stress --collectors sync --moments 2 --horizon 5 --no-resume   # a smoke run
    python -m benchmarks.signal_stress --collectors async --moments 20 --at 15   # the same moment, 20 times

A stop counts as in time when the run exits within ``--limit`` seconds of the signal (10 s: one
update plus the checkpoint write, and the workers' bounded shutdown).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _report

#: collector settings, by name: the overrides that select each
SETTINGS = {
    "sync": ["collector=sync"],
    "multi_sync": ["collector=multi_sync"],
    "async": ["collector=async"],
    "ray": ["collector=ray"],
    # four copies of the task per worker: a batch splits over every copy of every worker
    "sync-4": ["collector=sync", "collector.num_envs=4", "collector.frames_per_batch=200"],
    "multi_sync-4": ["collector=multi_sync", "collector.num_envs=4", "collector.frames_per_batch=200"],
    "async-4": ["collector=async", "collector.num_envs=4", "collector.frames_per_batch=200"],
    "ray-4": ["collector=ray", "collector.num_envs=4", "collector.frames_per_batch=200"],
}

#: a tiny run whose evaluations and checkpoints fall inside the horizon
TINY = ["loss=td3", "collector.frames_per_batch=100", "collector.init_random_frames=200", "optim.batch_size=32",
        "network.hidden_sizes=[32,32]", "eval.every=1000", "eval.episodes=1", "env.max_episode_steps=100",
        "checkpoint.every=500", "logger.every=500", "replay.size=5000"]

STOP_LINE = re.compile(r"cc-train: stopped by SIGTERM at frame (\d+); checkpoint written to (\S+);")


def session_processes(sid: int) -> list[int]:
    """The live processes of session ``sid`` (the run and whatever it started, Ray's daemons included)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields: state, ppid, pgrp, session, ...
            pids.append(int(stat.parent.name))
    return pids


def catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler of its own on ``signum`` now (its ``SigCgt`` mask)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(caught, 16) >> (signum - 1) & 1)


def cc_train(*overrides: str) -> list[str]:
    return [sys.executable, "-m", "cc_torchrl.train", *overrides]


def trial(setting: str, delay: float, run_dir: Path, frames: int, limit: float, resume: bool) -> dict:
    """One run stopped by SIGTERM ``delay`` seconds after its start, then resumed."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    args = [*TINY, *SETTINGS[setting], f"collector.total_frames={frames}", f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(cc_train(*args), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(delay)
    done_before = proc.poll() is not None
    # a signal before cc-train's handlers are in (the interpreter's own start) has its default action
    before_handlers = not done_before and not catches(proc.pid, signal.SIGTERM)
    sent = time.monotonic()
    if not done_before:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=60)
        hung = False
    except subprocess.TimeoutExpired:
        hung = True
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
    seconds = time.monotonic() - sent
    time.sleep(0.5)  # the workers' own exits
    left = session_processes(proc.pid)
    for pid in left:  # not to disturb the next trial
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    stop = STOP_LINE.search(err)
    row = {"setting": setting, "delay_s": round(delay, 2), "finished_before_signal": done_before,
           "before_handlers": before_handlers, "hung": hung,
           "exit": proc.returncode, "exit_s": round(seconds, 2), "stopped_at": int(stop[1]) if stop else None,
           "left_processes": len(left), "in_time": (not hung) and (done_before or seconds <= limit),
           "error": next((line for line in err.splitlines() if "error" in line.lower()), None)}
    summary = run_dir / "summary.json"
    # the signal came after the last batch: the run finished (its final evaluation, checkpoint and summary)
    row["completed"] = done_before or (summary.is_file() and stop is None)
    if resume and not done_before and not hung:
        result = subprocess.run(cc_train(*args, "resume=true"), env=env, capture_output=True, text=True, timeout=600)
        row["resume_exit"] = result.returncode
        row["resumed_frames"] = json.loads(summary.read_text())["frames"] if summary.is_file() else None
        if result.returncode != 0:
            row["resume_error"] = (result.stderr.strip().splitlines() or [""])[-1][-300:]
    elif done_before:
        row["resumed_frames"] = json.loads(summary.read_text())["frames"] if summary.is_file() else None
    row["ok"] = bool(row["in_time"] and row["exit"] == 0 and not row["left_processes"]
                     and (row["completed"] or stop is not None)
                     and (not resume or row.get("resumed_frames") == frames))
    return row


def markdown(rows: list[dict], args) -> str:
    title = f"SIGTERM {args.at:g} s after the start" if args.at is not None else "SIGTERM at random moments"
    lines = [f"# {title}, per collector\n\n`{_report.command('benchmarks.signal_stress')}`\n",
             f"{args.moments} moments per setting, "
             + (f"each {args.at:g} s" if args.at is not None else f"uniform in [0, {args.horizon}] s")
             + " after the start; a stop is in "
             f"time within {args.limit:g} s of the signal; the resume must end at {args.frames} frames.\n",
             "A run the signal reached after its last batch finishes instead (its final evaluation, checkpoint "
             "and summary), as it should; it is counted apart. So is a signal that came before cc-train's "
             "handlers were in (the process's SigCgt as it was sent): in the interpreter's own start, it has its "
             "default action (-15, nothing written, nothing to resume), and fails the checks.\n",
             "| setting | trials | stopped by the signal | finished instead | before the handlers | in time | exit 0 "
             "| seconds to exit (median / max) | hung | leftover processes | exact resumes | all checks |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for setting in dict.fromkeys(r["setting"] for r in rows):
        group = [r for r in rows if r["setting"] == setting]
        stopped = [r for r in group if not r.get("completed")]
        secs = sorted(r["exit_s"] for r in stopped) or [float("nan")]
        resumed = [r for r in group if "resumed_frames" in r]
        exact = sum(r.get("resumed_frames") == args.frames for r in resumed)
        lines.append(
            f"| {setting} | {len(group)} | {sum(r['stopped_at'] is not None for r in group)} "
            f"| {sum(bool(r.get('completed')) for r in group)} | {sum(bool(r.get('before_handlers')) for r in group)} "
            f"| {sum(r['in_time'] for r in group)} | {sum(r['exit'] == 0 for r in group)} "
            f"| {secs[len(secs) // 2]:.1f} / {secs[-1]:.1f} | {sum(r['hung'] for r in group)} "
            f"| {sum(r['left_processes'] for r in group)} | {exact} of {len(resumed)} | {sum(r['ok'] for r in group)} "
            f"of {len(group)} |")
    failed = [r for r in rows if not r["ok"]]
    if failed:
        lines += ["", "Trials that failed a check:", ""]
        lines += [f"- {r['setting']} at {r['delay_s']} s: `{json.dumps({k: v for k, v in r.items() if k != 'ok'})}`"
                  for r in failed]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--collectors", nargs="+", default=list(SETTINGS), choices=list(SETTINGS), metavar="SETTING",
                        help=f"collector settings, of {', '.join(SETTINGS)}")
    parser.add_argument("--moments", type=int, default=20, help="signals per setting")
    parser.add_argument("--horizon", type=float, default=30.0, help="latest moment, seconds after the start")
    parser.add_argument("--frames", type=int, default=3000, help="collector.total_frames of each run")
    parser.add_argument("--limit", type=float, default=10.0, help="seconds a stop may take")
    parser.add_argument("--seed", type=int, default=0, help="of the moments drawn")
    parser.add_argument("--at", type=float, default=None, metavar="SECONDS",
                        help="every signal this many seconds after the start, instead of at random moments")
    parser.add_argument("--no-resume", dest="resume", action="store_false", help="skip the resumes")
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the table here")
    args = _report.parse_args(parser, argv)
    if args.moments < 1 or args.horizon <= 0 or args.frames < 200 or args.frames % 200:
        parser.error(f"--moments={args.moments}, --horizon={args.horizon}, --frames={args.frames}: expected at least "
                     "one moment, a positive horizon and a multiple of 200 frames (a batch of every setting)")
    if args.at is not None and args.at < 0:
        parser.error(f"--at={args.at}: expected seconds after the start, at least 0")
    draw = random.Random(args.seed)
    moment = (lambda: args.at) if args.at is not None else (lambda: draw.uniform(0, args.horizon))
    rows = []
    with tempfile.TemporaryDirectory(prefix="signal_stress_") as tmp:
        for setting in args.collectors:
            for i in range(args.moments):
                row = trial(setting, moment(), Path(tmp) / f"{setting}_{i}", args.frames,
                            args.limit, args.resume)
                rows.append(row)
                print(json.dumps(row), flush=True)
    text = markdown(rows, args)
    print(text)
    _report.write_results(args.json, rows, args.markdown, lambda: text)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
