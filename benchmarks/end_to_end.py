"""End to end: whole-process wall time of ``cc-train`` against Stable-Baselines3, same work.

Both contenders train on HalfCheetah-v5 for the same number of frames, with the same
warm-up, 256-256 networks, batch 256 and one gradient step per collected frame, on the CPU,
with evaluation, checkpoints and logging off. Each run is a fresh process (start-up included);
contenders alternate, and the figure is the median ratio of frames per second.

Needs ``pip install stable-baselines3`` (the ``bench`` extra). Run from the repository root::

    python -m benchmarks.end_to_end                     # SAC and TD3, 3,000 frames, 2 rounds
    python -m benchmarks.end_to_end --algos sac --frames 5000 --rounds 3 --json out.json
    python -m benchmarks.end_to_end --markdown benchmarks/results/end_to_end.md
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time

from benchmarks import _report

SB3 = """
import numpy as np, torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise
algo, frames, warmup = {algo!r}, {frames}, {warmup}
torch.manual_seed(0)
common = dict(learning_starts=warmup, batch_size=256, train_freq=1, gradient_steps=1, device="cpu",
              policy_kwargs=dict(net_arch=[256, 256]), seed=0, verbose=0)
if algo == "sac":
    model = SAC("MlpPolicy", "HalfCheetah-v5", **common)
else:
    model = TD3("MlpPolicy", "HalfCheetah-v5", action_noise=NormalActionNoise(np.zeros(6), 0.1 * np.ones(6)),
                **common)
model.learn(frames)
"""


def run(cmd: list[str]) -> float:
    start = time.perf_counter()
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-3000:]}")
    return time.perf_counter() - start


def commands(algo: str, frames: int, warmup: int, run_dir: str) -> dict[str, list[str]]:
    cc = [
        sys.executable, "-m", "cc_torchrl.train", f"loss={algo}", "env=halfcheetah",
        f"collector.total_frames={frames}", f"collector.init_random_frames={warmup}",
        "network.hidden_sizes=[256,256]", "optim.batch_size=256", "optim.utd_ratio=1",
        "eval.episodes=0", "checkpoint.every=0", "logger=none", "device=cpu", f"hydra.run.dir={run_dir}",
    ]
    sb3 = [sys.executable, "-c", SB3.format(algo=algo, frames=frames, warmup=warmup)]
    return {"cc_torchrl": cc, "stable-baselines3": sb3}


def markdown(rows: list[dict], rounds: int) -> str:
    """The results as a Markdown table, headed by the command that produced them."""
    command = _report.command("benchmarks.end_to_end")
    lines = [
        f"Command: `{command}` (HalfCheetah-v5, 256-256 networks, batch 256, one update per collected "
        "frame, CPU, evaluation/checkpoints/logging off; whole-process wall time, start-up included; "
        f"median of {rounds} alternating rounds).",
        "",
        "| algo | frames | cc_torchrl frames/s | Stable-Baselines3 frames/s | ratio | target |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        lines.append(f"| {row['algo'].upper()} | {row['frames']} ({row['warmup']} warm-up) | "
                     f"{row['cc_torchrl frames/s']:.1f} | {row['stable-baselines3 frames/s']:.1f} | "
                     f"{row['ratio']:.2f}x | 1.5x |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["sac", "td3"])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the table here")
    args = parser.parse_args()
    rows = []
    for algo in args.algos:
        fps = {"cc_torchrl": [], "stable-baselines3": []}
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.rounds):
                for name, cmd in commands(algo, args.frames, args.warmup, f"{tmp}/run{i}").items():
                    fps[name].append(args.frames / run(cmd))
        row = {
            "algo": algo,
            "frames": args.frames,
            "warmup": args.warmup,
            **{f"{k} frames/s": statistics.median(v) for k, v in fps.items()},
            "ratio": statistics.median(a / b for a, b in zip(fps["cc_torchrl"], fps["stable-baselines3"], strict=True)),
        }
        rows.append(row)
        print(f"{algo:<4} {args.frames} frames ({args.warmup} warm-up)  cc_torchrl {row['cc_torchrl frames/s']:.1f}/s  "
              f"stable-baselines3 {row['stable-baselines3 frames/s']:.1f}/s  ratio {row['ratio']:.2f}x", flush=True)
    _report.write_results(args.json, rows, args.markdown, lambda: markdown(rows, args.rounds))


if __name__ == "__main__":
    main()
