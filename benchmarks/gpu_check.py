"""GPU check: the one command for a machine with a GPU -- the device's facts, the CUDA graph tests, the throughput.

In order, each step in its own process with its own time limit, all within ``--budget-s``
seconds of wall time (default 450: well inside 8 minutes):

1. the device's facts: name, compute capability, memory and multiprocessors as torch sees them,
   torch's CUDA and cuDNN versions, and ``nvidia-smi``'s driver version and output where it is
   installed (at most 60 s);
2. the captures themselves: ``python -m pytest tests/trainers/test_cudagraphs.py -k on_cuda -n0``
   (captured DDPG and TD3 steps equal to the checked ones, a replayed NaN step skipped, cc-train
   with ``cudagraphs=true``; at most 120 s);
3. ``benchmarks.gpu_throughput``'s runs: SAC and TD3 on HalfCheetah-v5 in its four modes, the
   published comparisons first (eager, then ``compile=true cudagraphs=true``, then each alone).
   Each run gets a share of the time left (the compiling modes half as much again), its frames
   are sized to that share from the published rate of its mode, and a run past its share is
   stopped; its learning-phase rate is then read from the rows it logged.

Before any of it, every run's ``cc-train`` overrides are composed and validated, so that a refused
argument costs a second, not the device's time. A step that fails or runs out of time costs its
own figure, not the rest: after each step ``gpu_throughput.md`` (the device, the commit, the
tests' outcome and the table, each figure next to the published H100 one: SAC 127 eager and 725
with ``torch.compile`` and CUDA graphs, TD3 272 and 936 frames/s) and ``gpu_throughput.json``
(the same, with each step's output) are written again, to ``benchmarks/results/`` on a CUDA device
or to ``--out``. The exit status is 0 only if every step passed and every run gave its figure.

``--device cpu`` runs the same steps on the CPU, with tiny runs (300 warm-up frames, then two rows
of 100), to check the script (the tests run it so); it writes to ``--out``, by default to a new
temporary folder, not to ``benchmarks/results/``. Run from the repository root::

    python -m benchmarks.gpu_check                    # on a machine with a GPU, after the README's install
    python -m benchmarks.gpu_check --budget-s 300 --algos td3
    python -m benchmarks.gpu_check --device cpu --algos td3 --modes eager --hidden 32 32 --batch-size 32
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _report, gpu_throughput
from benchmarks.gpu_throughput import MODES, PUBLISHED_H100

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
TESTS = ["tests/trainers/test_cudagraphs.py", "-k", "on_cuda", "-n0"]  # -n0: in this process, no test workers

#: the runs' order: the published comparisons first, so that a budget cut short loses the others
ORDER = ["eager", "compile+cudagraphs", "cudagraphs", "compile"]
#: a run's share of the time, relative to an eager run's (the compiling modes compile in their first updates)
WEIGHT = {"eager": 1.0, "cudagraphs": 1.0, "compile": 1.5, "compile+cudagraphs": 1.5}
#: seconds a run spends outside its learning phase (imports, CUDA context, environment, warm-up), and compiling
START_S, COMPILE_S = 20.0, 40.0
#: the share of a run's time its frames are sized to fill (the rest absorbs a slower rate than the guess)
FILL = 0.75
#: step limits, seconds; a run with less time than MIN_RUN_S left is skipped; STOP_S: the grace a stopped run gets
FACTS_S, TESTS_S, MIN_RUN_S, STOP_S = 60.0, 120.0, 25.0, 15.0

FACTS = """
import json, os, platform, sys
import torch
device = sys.argv[1]
facts = {"python": platform.python_version(), "torch": torch.__version__, "torch_cuda": torch.version.cuda,
         "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
         "cuda_available": torch.cuda.is_available()}
if device.startswith("cuda") and torch.cuda.is_available():
    p = torch.cuda.get_device_properties(torch.device(device))
    facts.update(name=p.name, capability=f"{p.major}.{p.minor}", memory_gib=round(p.total_memory / 2**30, 1),
                 multiprocessors=p.multi_processor_count, devices=torch.cuda.device_count(),
                 cudnn=torch.backends.cudnn.version())
print(json.dumps(facts))
"""


def guess_fps(algo: str, mode: str) -> float:
    """The rate a run's frames are sized from: the published H100 figure of its mode, or between the two.

    >>> guess_fps("sac", "eager"), round(guess_fps("sac", "cudagraphs"))
    (127, 303)
    """
    eager, graphs = PUBLISHED_H100[algo]
    return {"eager": eager, "compile+cudagraphs": graphs}.get(mode, math.sqrt(eager * graphs))


def sized_frames(algo: str, mode: str, seconds: float, warmup: int, log_every: int) -> int:
    """Frames for a run of ``seconds``: the warm-up, then whole logged rows at the guessed rate, at least two.

    >>> sized_frames("sac", "eager", 60, 1000, 500), sized_frames("td3", "compile", 10, 1000, 500)
    (4500, 2000)
    """
    busy = START_S + (COMPILE_S if MODES[mode][0] else 0.0)
    rows = int(guess_fps(algo, mode) * max(seconds - busy, 0.0) * FILL // log_every)
    return warmup + max(rows, 2) * log_every


def plan(algos: list[str], modes: list[str]) -> list[tuple[str, str]]:
    """The runs, in the order they run.

    >>> plan(["sac", "td3"], ["compile", "eager"])
    [('sac', 'eager'), ('td3', 'eager'), ('sac', 'compile'), ('td3', 'compile')]
    """
    return [(algo, mode) for mode in ORDER if mode in modes for algo in algos]


def bounded(cmd: list[str], timeout_s: float) -> tuple[float, int | None, str]:
    """``cmd`` with a time limit: ``(seconds, exit status or None if stopped, its output)``."""
    start = time.perf_counter()
    try:
        result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=max(timeout_s, 1.0))
    except subprocess.TimeoutExpired as err:
        out = err.stdout or b""
        return time.perf_counter() - start, None, out.decode(errors="replace") if isinstance(out, bytes) else out
    except OSError as err:  # not installed
        return time.perf_counter() - start, 127, str(err)
    return time.perf_counter() - start, result.returncode, result.stdout + result.stderr


def commit() -> str:
    """The checkout's commit (and whether it has uncommitted changes), or why it is unknown."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown (git did not answer)"
    if head.returncode != 0:
        return "unknown (not a git checkout; give --commit)"
    return head.stdout.strip() + (" with uncommitted changes" if dirty.stdout.strip() else "")


class Check:
    """The run's record: what each step found, written out again after every step."""

    def __init__(self, args, out: Path, commit: str):
        self.args, self.out, self.start, self.finished = args, out, time.perf_counter(), False
        self.record = {"command": _report.command("benchmarks.gpu_check"), "device": args.device,
                       "device_name": None, "commit": commit,
                       "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                       "budget_s": args.budget_s, "seconds": 0.0, "facts": {}, "nvidia_smi": None, "steps": [],
                       "rows": [], "published_h100": PUBLISHED_H100,
                       "sizes": {"hidden": args.hidden, "batch_size": args.batch_size, "warmup": args.warmup,
                                 "log_every": args.log_every}}

    def left(self) -> float:
        return self.args.budget_s - (time.perf_counter() - self.start)

    def say(self, text: str) -> None:
        print(f"[{time.perf_counter() - self.start:4.0f} s] {text}", flush=True)

    def step(self, name: str, status: str, detail: str, seconds: float, output: str = "") -> None:
        self.record["steps"].append({"step": name, "status": status, "detail": detail, "seconds": round(seconds, 1),
                                     "output": output[-6000:]})
        self.say(f"{name}: {detail}")
        self.write()

    def write(self) -> None:
        self.record["seconds"] = round(time.perf_counter() - self.start, 1)
        order = {(a, m): i for i, (a, m) in enumerate((a, m) for a in self.args.algos for m in MODES)}
        self.record["rows"].sort(key=lambda r: order[r["algo"], r["mode"]])
        self.out.mkdir(parents=True, exist_ok=True)
        _report.write_results(str(self.out / "gpu_throughput.json"), self.record,
                              str(self.out / "gpu_throughput.md"), self.markdown)

    def markdown(self) -> str:
        r, facts, args = self.record, self.record["facts"], self.args
        if facts.get("name"):
            device = (f"{facts['name']} (compute capability {facts['capability']}, {facts['memory_gib']} GiB, "
                      f"{facts['multiprocessors']} multiprocessors)")
        else:
            device = "CPU" if not args.device.startswith("cuda") else "unknown (the facts step gave none)"
        if facts.get("driver"):
            device += f", driver {facts['driver']}"
        if facts.get("torch"):
            device += (f"; torch {facts['torch']} (CUDA {facts['torch_cuda']}, cuDNN {facts.get('cudnn', '–')}); "
                       f"{facts['cpus']} CPUs ({facts['cpu']})")
        steps = "; ".join(f"{s['step']}: {s['detail']}" for s in r["steps"])
        sized = "frames sized to it" if args.device.startswith("cuda") and not args.frames else "fixed frames"
        lines = [f"Command: `{r['command']}` ({gpu_throughput.work(args.hidden, args.batch_size)}; a budget of "
                 f"{args.budget_s:.0f} s, {sized}; started {r['started']}, {r['seconds']:.0f} s "
                 f"{'in all' if self.finished else 'so far'}).",
                 "", f"Device: {device}. Commit: {r['commit']}.", "", f"Steps: {steps or 'none yet'}.", "",
                 *gpu_throughput.table(r["rows"], gpu_throughput.comparable(args.device, args.hidden,
                                                                           args.batch_size))]
        return "\n".join(lines) + "\n"

    def failed(self) -> list[str]:
        bad = [f"{s['step']}: {s['detail']}" for s in self.record["steps"] if s["status"] != "passed"]
        return bad + [f"{r['algo']} {r['mode']}: {r['detail']}" for r in self.record["rows"]
                      if r["learning_fps"] is None]


def facts_step(check: Check) -> None:
    limit = min(FACTS_S, check.left())
    seconds, code, out = bounded([sys.executable, "-c", FACTS, check.args.device], limit)
    smi_s, smi_code, smi = bounded(["nvidia-smi"], min(10.0, max(check.left(), 1.0)))
    if smi_code == 0:
        check.record["nvidia_smi"] = smi
        _, q_code, query = bounded(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"], 10.0)
        if q_code == 0 and query.strip():
            check.record["facts"]["driver"] = query.strip().splitlines()[0]
    seconds += smi_s
    if code is None:
        return check.step("device facts", "timed out", f"timed out after {limit:.0f} s", seconds, out)
    try:
        check.record["facts"].update(json.loads(out.strip().splitlines()[-1]) if code == 0 else {})
    except (json.JSONDecodeError, IndexError):
        code = code or 1
    if code != 0:
        return check.step("device facts", "failed", f"failed (exit {code}): {_last_line(out)}", seconds, out)
    f = check.record["facts"]
    what = f.get("name", f"CPU ({f['cpu']}, {f['cpus']} cores)")
    check.record["device_name"] = f.get("name", "CPU")
    check.step("device facts", "passed", f"{what}, torch {f['torch']}, done in {seconds:.0f} s", seconds,
               out + (smi if smi_code == 0 else ""))


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def tests_step(check: Check) -> None:
    name = f"CUDA graph tests (`python -m pytest {shlex.join(TESTS)}`)"
    limit = min(TESTS_S, check.left() - STOP_S)
    if limit < 10:
        return check.step(name, "skipped", f"skipped: {check.left():.0f} s left of the budget", 0.0)
    seconds, code, out = bounded([sys.executable, "-m", "pytest", *TESTS, "-q"], limit)
    summary = next((line.strip("= ") for line in reversed(out.splitlines())
                    if re.search(r"\d+ (passed|failed|skipped|errors?|deselected)", line)), _last_line(out))
    if code is None:
        status, detail = "timed out", f"timed out after {limit:.0f} s"
    elif code != 0:
        status, detail = "failed", f"failed (exit {code}): {summary}"
    elif check.args.device.startswith("cuda") and ("skipped" in summary or "passed" not in summary):
        status, detail = "failed", f"{summary}: the captures were not checked on the device"
    else:
        status, detail = "passed", summary
    check.step(name, status, detail, seconds, out)


def throughput_step(check: Check, work_dir: Path) -> None:
    args = check.args
    runs = plan(args.algos, args.modes)
    sizes = dict(hidden=args.hidden, batch_size=args.batch_size, log_every=args.log_every)
    start = time.perf_counter()
    for i, (algo, mode) in enumerate(runs):
        left = check.left() - STOP_S
        weights = [WEIGHT[m] for _, m in runs[i:]]
        share = left * WEIGHT[mode] / sum(weights)
        if share < MIN_RUN_S:
            row = {"algo": algo, "mode": mode, "frames": None, "warmup": args.warmup, "wall_s": 0.0, "fps": None,
                   "learning_fps": None, "update_share": None, "published_h100": gpu_throughput.published(algo, mode),
                   "status": "skipped",
                   "detail": f"skipped: {max(share, 0):.0f} s of the budget for it, under the {MIN_RUN_S:.0f} s a run "
                             "needs"}
        else:
            if args.frames:
                frames = args.frames
            elif args.device.startswith("cuda"):
                frames = sized_frames(algo, mode, share, args.warmup, args.log_every)
            else:
                frames = args.warmup + 2 * args.log_every
            row = gpu_throughput.measure(algo, mode, args.device, frames, args.warmup, work_dir / f"{algo}_{mode}",
                                         max(share, MIN_RUN_S), **sizes)
        check.record["rows"].append(row)
        figure = "–" if row["learning_fps"] is None else f"{row['learning_fps']:.1f}"
        check.say(f"{algo} {mode}: {row['frames'] or 'no'} frames, learning phase {figure} frames/s "
                  f"(published H100: {row['published_h100'] or '–'}); {row['detail']}")
        check.write()
    rows = check.record["rows"]
    done = sum(r["learning_fps"] is not None for r in rows)
    status = "passed" if done == len(rows) else "failed"
    runs_text = f"{len(rows)} run{'' if len(rows) == 1 else 's'}"
    check.step("throughput", status, f"{runs_text}, {done} with a learning-phase figure", time.perf_counter() - start)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gpu_check", description=__doc__.splitlines()[0])
    positive = gpu_throughput.positive
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N, or cpu to check the script")
    p.add_argument("--budget-s", type=float, default=450.0, help="wall-clock seconds for every step together")
    p.add_argument("--algos", nargs="+", choices=sorted(PUBLISHED_H100), default=["sac", "td3"])
    p.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    p.add_argument("--frames", type=positive, default=None,
                   help="frames of every run (default: sized to the budget on CUDA, the fewest that give a figure "
                        "on the CPU)")
    p.add_argument("--warmup", type=positive, default=None, help="random frames first (default 1000; CPU 300)")
    p.add_argument("--log-every", type=positive, default=None,
                   help="frames between logged rows (default 500; CPU 100)")
    p.add_argument("--hidden", type=positive, nargs="+", default=gpu_throughput.HIDDEN, help="(checks only)")
    p.add_argument("--batch-size", type=positive, default=gpu_throughput.BATCH_SIZE, help="(checks only)")
    p.add_argument("--out", type=Path, default=None,
                   help="where gpu_throughput.md and .json go (default: benchmarks/results/ on CUDA, a new "
                        "temporary folder on the CPU)")
    p.add_argument("--commit", default=None, help="the commit to record (default: git's, where this is a checkout)")
    return p


def main(argv: list[str] | None = None) -> None:
    p = parser()
    args = _report.parse_args(p, argv)
    cuda = args.device.startswith("cuda")
    if not math.isfinite(args.budget_s) or args.budget_s < 60:
        p.error(f"--budget-s={args.budget_s:g} is too short; expected at least 60 seconds")
    args.warmup = args.warmup or (1000 if cuda else 300)
    args.log_every = args.log_every or (gpu_throughput.LOG_EVERY if cuda else 100)
    gpu_throughput.check_sizes(p, args.frames or args.warmup + 2 * args.log_every, args.warmup, args.log_every,
                               args.batch_size)
    problem = gpu_throughput.cuda_problem(args.device)
    if problem:
        p.error(problem)
    try:  # every run's overrides, as cc-train composes and validates them, before any time is spent
        gpu_throughput.check_commands([
            gpu_throughput.command(algo, args.device, mode, args.frames or args.warmup + 2 * args.log_every,
                                   args.warmup, Path("."), args.hidden, args.batch_size, args.log_every)
            for algo, mode in plan(args.algos, args.modes)])
    except ValueError as err:
        p.error(str(err))
    out = args.out or (RESULTS if cuda else Path(tempfile.mkdtemp(prefix="gpu_check_")))
    check = Check(args, out, args.commit or commit())
    check.say(f"{args.device}: results to {out / 'gpu_throughput.md'} and .json; budget {args.budget_s:.0f} s")
    check.write()
    facts_step(check)
    tests_step(check)
    with tempfile.TemporaryDirectory(prefix="gpu_runs_") as work_dir:
        throughput_step(check, Path(work_dir))
    check.finished = True
    check.write()
    bad = check.failed()
    check.say(f"done; results in {out / 'gpu_throughput.md'} and {out / 'gpu_throughput.json'}")
    if bad:
        print(f"error: {len(bad)} step(s) or run(s) gave no result: " + "; ".join(bad), file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
