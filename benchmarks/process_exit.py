"""A command's end: Python's own exit against :func:`cc_torchrl.trainers.signals.end_after`, which the console
scripts use (the interpreter's tear-down skipped, everything before it done).

Two measures, each with the two endings alternated round by round in fresh processes:

- ``exit``: a process that imports what ``cc-train`` imports (torch, TorchRL's collectors and envs,
  gymnasium), then ends; the seconds from its last statement to its exit, as the parent sees it.
- ``run``: a whole tiny ``cc-train`` run (300 frames of TD3 on Pendulum), start to exit.

Run on a quiet machine: ``python -m benchmarks.process_exit --rounds 5``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

from benchmarks import _report

IMPORTS = "import torch, torchrl.collectors, torchrl.envs, gymnasium, time\n"
#: the two endings of a process: Python's own, and end_after's
ENDINGS = {
    "python": IMPORTS + "def main():\n    print(time.monotonic(), flush=True)\nmain()\n",
    "end_after": IMPORTS + "from cc_torchrl.trainers.signals import end_after\n"
                           "def main():\n    print(time.monotonic(), flush=True)\nend_after(main)\n",
}
TINY_RUN = ["loss=td3", "collector.frames_per_batch=100", "collector.init_random_frames=100", "optim.batch_size=32",
            "network.hidden_sizes=[32,32]", "eval.every=300", "eval.episodes=1", "env.max_episode_steps=100",
            "collector.total_frames=300", "logger=csv"]
#: the two ways to run cc-train: main() with Python's exit, and the console script's command()
RUNS = {"python": "import sys; from cc_torchrl.train import main; sys.argv[0] = 'cc-train'; main()",
        "end_after": "import sys; from cc_torchrl.train import command; sys.argv[0] = 'cc-train'; command()"}


def exit_seconds(ending: str) -> float:
    """Seconds from the process's last statement to its exit."""
    with subprocess.Popen([sys.executable, "-c", ENDINGS[ending]], stdout=subprocess.PIPE, text=True) as proc:
        last = float(proc.stdout.readline())
        proc.wait()
        return time.monotonic() - last  # (CLOCK_MONOTONIC: one clock for every process of the machine)


def run_seconds(ending: str) -> float:
    """Seconds of a tiny cc-train run, start to exit."""
    with tempfile.TemporaryDirectory() as run_dir:
        start = time.monotonic()
        subprocess.run([sys.executable, "-c", RUNS[ending], *TINY_RUN, f"hydra.run.dir={run_dir}"], check=True,
                       capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        return time.monotonic() - start


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="alternations of the two endings per measure")
    parser.add_argument("--measures", nargs="+", choices=("exit", "run"), default=["exit", "run"])
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the table here")
    args = _report.parse_args(parser, argv)
    measures = {name: {"exit": exit_seconds, "run": run_seconds}[name] for name in args.measures}
    seconds = {(m, e): [] for m in measures for e in ENDINGS}
    for _ in range(args.rounds):
        for name, measure in measures.items():
            for ending in ENDINGS:
                seconds[name, ending].append(measure(ending))
    rows = [{"measure": name, "python_s": statistics.median(seconds[name, "python"]),
             "end_after_s": statistics.median(seconds[name, "end_after"]),
             "python_all": seconds[name, "python"], "end_after_all": seconds[name, "end_after"]}
            for name in measures]
    for row in rows:
        row["ratio"] = row["end_after_s"] / row["python_s"]

    def markdown() -> str:
        lines = [f"# A command's end: Python's exit against end_after\n\n"
                 f"`{_report.command('benchmarks.process_exit')}`\n",
                 f"Medians of {args.rounds} rounds, the two endings alternated in fresh processes.\n",
                 "| measure | Python's exit (s) | end_after (s) | ratio | all, Python's | all, end_after |",
                 "|---|---|---|---|---|---|"]
        for row in rows:
            spread = [" ".join(f"{s:.2f}" for s in row[key]) for key in ("python_all", "end_after_all")]
            lines.append(f"| {row['measure']} | {row['python_s']:.2f} | {row['end_after_s']:.2f} | "
                         f"{row['ratio']:.2f} | {spread[0]} | {spread[1]} |")
        return "\n".join(lines) + "\n"

    print(markdown())
    _report.write_results(args.json, rows, args.markdown, markdown)
    return {"rows": rows}


if __name__ == "__main__":
    main()
