"""Environment step: what a collector pays per frame for the environment, before and after the float32 cast moved.

MuJoCo's observations are float64 and the networks float32. The pipeline used to build each
environment as TorchRL's ``GymEnv`` followed by ``DoubleToFloat`` (a TorchRL transform that
casts the observation specs and tensors on every step) and ``InitTracker``. It now casts the
numpy observation with gymnasium's ``TransformObservation`` before TorchRL wraps the
environment (``cc_torchrl.envs.make_env``), so TorchRL never sees a float64 entry and
``DoubleToFloat`` is left out; and it adds the ``InitTracker`` only where the acting policy
resets on episode starts (OU noise). The observations are the same numbers (both are a float64
to float32 cast; ``tests/trainers/test_env_step.py`` checks it step by step). No device is
given to the environment either: TorchRL then does not move each step's entries to one.

Contenders, each driving a ``torchrl.collectors.Collector`` with a random policy on one
environment (frames/s of one batch after the first):

* ``before``: ``TransformedEnv(GymEnv(name), DoubleToFloat())`` + ``InitTracker()``;
* ``after``: ``make_env(name, seed=0, track_episode_starts=False)``, as ``cc-train`` builds
  it for every policy but OU's;
* ``after, OU``: ``make_env(name, seed=0)``, with the ``InitTracker`` (``cc-train``'s
  environment for ``loss.exploration=ou``);
* ``TorchRL floor``: ``GymEnv(name)`` alone, without transforms (float64 observations: not
  usable by the networks, only what TorchRL's wrapper costs).

and, for scale, gymnasium's own ``env.step`` with numpy actions (no TorchRL at all). Rounds of
the contenders alternate in one process; the ratio is the median of the per-round ratios.

Run from the repository root, on an otherwise idle machine::

    python -m benchmarks.env_step --markdown benchmarks/results/env_step.md
    python -m benchmarks.env_step --envs Pendulum-v1 --rounds 3 --frames 500
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
from torchrl.collectors import Collector
from torchrl.envs import DoubleToFloat, GymEnv, InitTracker, TransformedEnv
from torchrl.envs.utils import RandomPolicy

from benchmarks import _report
from cc_torchrl.envs import env_spec, make_env

ENVS = ("HalfCheetah-v5", "Hopper-v5", "Pendulum-v1")


def before(name: str):
    env = TransformedEnv(GymEnv(name), DoubleToFloat())
    env.append_transform(InitTracker())
    env.set_seed(0)
    return env


def floor(name: str):
    env = GymEnv(name)
    env.set_seed(0)
    return env


CONTENDERS = {
    "before": before,
    "after": lambda name: make_env(name, seed=0, track_episode_starts=False),
    "after, OU": lambda name: make_env(name, seed=0),
    "TorchRL floor": floor,
}


def gymnasium_us(name: str, frames: int) -> float:
    """Microseconds per ``env.step`` of the gymnasium env itself (resets included)."""
    env = gym.make(env_spec(name), disable_env_checker=True)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(frames)]
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / frames * 1e6


def time_env(name: str, rounds: int, frames: int) -> dict:
    """Frames/s per contender (each round: one timed batch of each, in turn) and the ratios."""
    collectors, fps = {}, {key: [] for key in CONTENDERS}
    for key, make in CONTENDERS.items():
        env = make(name)
        collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=frames, total_frames=-1)
        batches = iter(collector)
        next(batches)  # the first batch includes the collector's start
        collectors[key] = (collector, batches)
    try:
        for _ in range(rounds):
            for key, (_, batches) in collectors.items():
                start = time.perf_counter()
                next(batches)
                fps[key].append(frames / (time.perf_counter() - start))
    finally:
        for collector, _ in collectors.values():
            collector.shutdown()
    row = {"env": name, "rounds": fps, **{f"{key} frames/s": statistics.median(v) for key, v in fps.items()},
           "gymnasium us": statistics.median(gymnasium_us(name, frames) for _ in range(rounds))}
    row["after / before"] = statistics.median(a / b for a, b in zip(fps["after"], fps["before"], strict=True))
    for key in CONTENDERS:
        row[f"{key} us"] = 1e6 / row[f"{key} frames/s"]
    print(f"{name:<16} " + "  ".join(f"{k} {row[f'{k} frames/s']:7.0f} frames/s" for k in CONTENDERS)
          + f"  gymnasium {row['gymnasium us']:.0f} us  after/before {row['after / before']:.2f}x", flush=True)
    return row


def markdown(rows: list[dict], threads: int, frames: int) -> str:
    """The results as a Markdown table, headed by the command that produced them."""
    lines = [
        f"Command: `{_report.command('benchmarks.env_step')}` (one environment, a random policy in a "
        f"torchrl.collectors.Collector; {frames} frames per timed batch, rounds alternate in one process, "
        f"median per-round ratio; {threads} threads). Before: GymEnv + DoubleToFloat + InitTracker; after: "
        "make_env as cc-train builds it for every policy but OU's (gymnasium casts the observation to float32, "
        "then GymWrapper, no device); after, OU: the same with its InitTracker; TorchRL floor: GymEnv alone "
        "(float64 observations); gymnasium: env.step with numpy actions, no TorchRL.",
        "",
        "| env | before us/frame | after us/frame | after, OU us/frame | TorchRL floor us/frame | gymnasium us/step "
        "| after / before |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        lines.append(f"| {row['env']} | {row['before us']:.0f} | {row['after us']:.0f} | {row['after, OU us']:.0f} | "
                     f"{row['TorchRL floor us']:.0f} | {row['gymnasium us']:.0f} | {row['after / before']:.2f}x |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.env_step", description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--frames", type=int, default=2000, help="frames per timed batch")
    _report.add_common_arguments(parser)
    args = _report.parse_args(parser, argv)
    threads = _report.start(args)
    np.random.seed(0)
    rows = [time_env(name, args.rounds, args.frames) for name in args.envs]
    _report.write_results(args.json, {"threads": threads, "frames": args.frames, "rows": rows},
                          args.markdown, lambda: markdown(rows, threads, args.frames))


if __name__ == "__main__":
    main()
