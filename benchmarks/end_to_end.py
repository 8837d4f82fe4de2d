"""End to end: whole-process frames/s of ``cc-train`` against Stable-Baselines3, same work, per collection setting.

Both contenders train on HalfCheetah-v5 for the same number of frames, with the same warm-up,
256-256 networks, batch 256 and one gradient step per collected frame (with N environments,
N gradient steps per vector step in SB3, ``optim.utd_ratio=1`` in cc-train), on the CPU, with
evaluation and checkpoints off. Each run is a fresh process; contenders alternate, and the
figure is the median over rounds. The settings:

* ``one``        one environment (SB3: one environment);
* ``four``       ``collector.num_envs=4``, gymnasium's ``SyncVectorEnv`` (SB3: ``DummyVecEnv`` of 4);
* ``four_async`` ``collector.num_envs=4 collector.vectorization=async`` (gymnasium's
  ``AsyncVectorEnv``: one process per copy) against the same SB3 run;
* ``serial``/``parallel`` ``collector.num_envs=4`` through TorchRL's ``SerialEnv``/``ParallelEnv``;
* ``async``      ``collector=async``: one worker collects while this process learns (SB3: one env);
* ``ray``        ``collector=ray``: the same with one Ray actor, on a local Ray instance the run
  starts (its start-up counts in the whole-process rate; needs the ``ray`` extra).

Besides the whole-process rate (start-up and the warm-up's random frames included), each cc-train
run's *learning-phase* rate is read from its own log (``train/fps`` rows after the warm-up), and
the pipeline's *update-only* rate -- the same ``UpdateStep`` sampling the same replay buffer, no
environment -- is timed in this process, so the share of time spent outside the update is visible.
The run's own clock gives the same share from within the run (``time/update_share``, the
learning phase's mean): a figure from one process, free of the drift between this process's
timing and the run's, and with it the run's *in-run update rate* (learning-phase frames/s over
that share, one update per frame);
so is SB3's (its own ``model.train`` over a buffer of random frames), alternating with it: with one
update per frame the update takes most of both contenders' frames, so the update-only ratio is
about as high as the learning phase's can go.

Needs ``pip install stable-baselines3`` (the ``bench`` extra). Run from the repository root::

    python -m benchmarks.end_to_end                               # TD3 and SAC, every setting
    python -m benchmarks.end_to_end --algos td3 --settings one four --frames 5000 --rounds 3
    python -m benchmarks.end_to_end --json benchmarks/results/end_to_end.json \\
        --markdown benchmarks/results/end_to_end.md
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import _report

SB3 = """
import json, time
import numpy as np, torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
algo, frames, warmup, n_envs, log_every = {algo!r}, {frames}, {warmup}, {n_envs}, {log_every}
torch.manual_seed(0)
env = make_vec_env("HalfCheetah-v5", n_envs=n_envs, seed=0)
common = dict(learning_starts=warmup, batch_size=256, train_freq=1, gradient_steps=n_envs, device="cpu",
              policy_kwargs=dict(net_arch=[256, 256]), seed=0, verbose=0)
if algo == "sac":
    model = SAC("MlpPolicy", env, **common)
else:
    model = TD3("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(6), 0.1 * np.ones(6)), **common)
marks = {{}}
class Clock(BaseCallback):
    def _on_step(self):
        if self.num_timesteps >= warmup + log_every and "start" not in marks:
            marks["start"] = (self.num_timesteps, time.perf_counter())
        return True
model.learn(frames, callback=Clock())
first, t0 = marks["start"]
print(json.dumps({{"learning_fps": (model.num_timesteps - first) / (time.perf_counter() - t0)}}))
"""

#: setting -> (cc-train overrides, SB3 environments)
SETTINGS = {
    "one": ([], 1),
    "four": (["collector.num_envs=4"], 4),
    "four_async": (["collector.num_envs=4", "collector.vectorization=async"], 4),
    "serial": (["collector.num_envs=4", "collector.vectorization=serial"], 4),
    "parallel": (["collector.num_envs=4", "collector.vectorization=parallel"], 4),
    "async": (["collector=async", "collector.num_workers=1"], 1),
    "ray": (["collector=ray", "collector.num_workers=1"], 1),
}
#: the frames/s ratio to SB3 each setting should reach
TARGETS = {"one": 1.3, "four": 1.5, "four_async": 1.5}
#: the learning-phase rate, as a share of the update-only rate, that one environment should reach
UPDATE_SHARE_TARGET = 0.9
COMMON = ["network.hidden_sizes=[256,256]", "optim.batch_size=256", "optim.utd_ratio=1", "eval.episodes=0",
          "checkpoint.every=0", "checkpoint.final=false", "logger=csv", "device=cpu", "health.enabled=false"]


def run(cmd: list[str]) -> tuple[float, str]:
    start = time.perf_counter()
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{result.stderr[-3000:]}")
    return time.perf_counter() - start, result.stdout


def _scalars(run_dir: Path, name: str) -> list[tuple[float, float]]:
    with open(run_dir / "logs" / "scalars" / f"{name}.csv") as f:
        return [(float(r[0]), float(r[1])) for r in csv.reader(f)]


def learning_phase(run_dir: Path, warmup: int) -> tuple[float, float]:
    """``(frames/s, update share)`` between the first ``train/fps`` row past the warm-up and the last, from
    the run's own log; the update share is the mean of ``time/update_share`` over the windows in between
    (the share of the wall time the run spent in its updates)."""
    rows = [(frames, frames / fps) for frames, fps in _scalars(run_dir, "train/fps") if frames > warmup]
    if len(rows) < 2:
        raise ValueError(f"{run_dir} logged {len(rows)} train/fps row(s) after the warm-up of {warmup} frames; "
                         "expected at least 2 (train longer, or log more often)")
    (f0, t0), (f1, t1) = rows[0], rows[-1]
    shares = [share for frames, share in _scalars(run_dir, "time/update_share") if f0 < frames <= f1]
    return (f1 - f0) / (t1 - t0), statistics.fmean(shares)


def cc_command(algo: str, setting: str, frames: int, warmup: int, run_dir: Path, log_every: int = 500) -> list[str]:
    return [sys.executable, "-m", "cc_torchrl.train", f"loss={algo}", "env=halfcheetah",
            f"collector.total_frames={frames}", f"collector.init_random_frames={warmup}", *COMMON,
            f"logger.every={log_every}", *SETTINGS[setting][0], f"hydra.run.dir={run_dir}"]


def _our_updates(algo: str, frames: int = 10_000):
    """The pipeline's own update step on HalfCheetah's shapes, over a replay buffer filled with ``frames`` random
    frames: ``n -> None``."""
    from hydra import compose, initialize_config_module

    from cc_torchrl.algorithms import spec_named
    from cc_torchrl.configs import register_configs
    from cc_torchrl.console import quiet_dependencies
    from cc_torchrl.data import make_replay_buffer
    from cc_torchrl.envs import make_env
    from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_target_updater
    from cc_torchrl.trainers.update import UpdateStep

    quiet_dependencies()
    register_configs()
    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"loss={algo}", "env=halfcheetah", *COMMON])
    env = make_env(cfg.env.name, seed=0)
    spec = spec_named(algo)
    loss = build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name)
    step = UpdateStep(loss, build_optimizers(loss, cfg.optim, algorithm=spec),
                      build_target_updater(loss, cfg.target_updater, algorithm=spec),
                      policy_delay=cfg.loss.policy_delay, max_grad_norm=cfg.optim.max_grad_norm, algorithm=spec)
    buffer = make_replay_buffer("uniform", size=frames, batch_size=256, seed=0)
    data = env.rollout(frames, break_when_any_done=False)
    buffer.extend(data.select(*loss.in_keys, ("next", "done"), ("next", "truncated"), strict=False))

    def updates(n: int) -> None:
        for _ in range(n):
            step(buffer)

    return updates


def _sb3_updates(algo: str, frames: int = 10_000):
    """Stable-Baselines3's own gradient steps (``model.train``: sampling, losses, optimizers, policy delay,
    targets) at the same settings, over a buffer of ``frames`` random frames: ``n -> None``."""
    import numpy as np
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    env = make_vec_env("HalfCheetah-v5", n_envs=1, seed=0)
    common = dict(learning_starts=frames, batch_size=256, device="cpu", policy_kwargs=dict(net_arch=[256, 256]),
                  seed=0, verbose=0)
    model = (SAC("MlpPolicy", env, **common) if algo == "sac" else
             TD3("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(6), 0.1 * np.ones(6)), **common))
    model.learn(frames)  # the warm-up's random frames only: fills the buffer, sets up the logger

    def updates(n: int) -> None:
        model.train(gradient_steps=n, batch_size=256)

    return updates


def update_only_rates(algo: str, seconds: float, frames: int = 10_000) -> tuple[float, float]:
    """Updates/s of the pipeline's update step and of SB3's ``train``, no environment, alternating in this process.

    Each contender runs about ``seconds / 5`` seconds per round, five rounds; the medians are returned. Their
    ratio is the ceiling of the learning phase's ratio, where both spend most of a frame in the update.
    """
    contenders = (_our_updates(algo, frames), _sb3_updates(algo, frames))
    for updates in contenders:
        updates(20)
    rates: tuple[list[float], list[float]] = ([], [])
    for _ in range(5):
        for updates, out in zip(contenders, rates, strict=True):
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds / 5:
                updates(10)
                n += 10
            out.append(n / (time.perf_counter() - start))
    return statistics.median(rates[0]), statistics.median(rates[1])


def markdown(rows: list[dict], rounds: int) -> str:
    """The results as a Markdown table, headed by the command that produced them."""
    command = _report.command("benchmarks.end_to_end")
    lines = [
        f"Command: `{command}` (HalfCheetah-v5, 256-256 networks, batch 256, one update per collected frame, CPU, "
        "evaluation and checkpoints off; whole-process wall time with start-up and warm-up, and the learning "
        f"phase's rate from the run's log; median of {rounds} alternating rounds).",
        "",
        "| algo | setting | frames | cc_torchrl frames/s | Stable-Baselines3 frames/s | ratio | target | "
        "cc_torchrl learning-phase frames/s | SB3 learning-phase frames/s | update-only updates/s | "
        "learning phase / update-only | update share in the run | in-run update rate | "
        "SB3 update-only updates/s | update-only ratio |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        target = TARGETS.get(row["setting"])
        share = row["learning_fps"] / row["update_only"]
        share_target = f" (target {UPDATE_SHARE_TARGET:.0%})" if row["setting"] == "one" else ""
        lines.append(
            f"| {row['algo'].upper()} | {row['setting']} | {row['frames']} ({row['warmup']} warm-up) | "
            f"{row['cc_fps']:.1f} | {row['sb3_fps']:.1f} | {row['ratio']:.2f}x | "
            f"{f'{target}x' if target else '–'} | {row['learning_fps']:.1f} | {row['sb3_learning_fps']:.1f} | "
            f"{row['update_only']:.1f} | {share:.0%}{share_target} | {row['update_share']:.0%} | "
            f"{row['learning_fps'] / row['update_share']:.1f} | {row['sb3_update_only']:.1f} | "
            f"{row['update_only'] / row['sb3_update_only']:.2f}x |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.end_to_end", description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["td3", "sac"])
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS),
                        default=["one", "four", "four_async", "async", "ray"])
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--update-seconds", type=float, default=5.0,
                        help="how long to time each contender's update-only rate")
    parser.add_argument("--update-frames", type=int, default=10_000,
                        help="random frames in the replay buffer the update-only rates sample")
    parser.add_argument("--log-every", type=int, default=500,
                        help="frames between the rows a run logs (the learning phase starts at the first after the "
                             "warm-up)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--markdown", default=None, help="also write the table here")
    args = _report.parse_args(parser, argv)
    for name in ("rounds", "log_every"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)}: expected a whole number >= 1")
    if args.frames < args.warmup + 2 * args.log_every:
        parser.error(f"--frames={args.frames} leaves fewer than two logged rows after --warmup={args.warmup} (a row "
                     f"every --log-every={args.log_every} frames); expected --frames >= "
                     f"{args.warmup + 2 * args.log_every}")
    if args.warmup < 256:
        parser.error(f"--warmup={args.warmup}: expected at least a batch, 256 frames (the updates start once the "
                     "replay holds one)")
    if args.update_frames < 256:
        parser.error(f"--update-frames={args.update_frames}: expected at least one batch, 256 frames")
    rows = []
    for algo in args.algos:
        update_only, sb3_update_only = update_only_rates(algo, args.update_seconds, args.update_frames)
        sb3_runs: dict[int, list[tuple[float, float]]] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for setting in args.settings:
                n_envs = SETTINGS[setting][1]
                cc, learning, update_share = [], [], []
                for i in range(args.rounds):
                    run_dir = Path(tmp) / f"{setting}{i}"
                    wall, _ = run(cc_command(algo, setting, args.frames, args.warmup, run_dir, args.log_every))
                    cc.append(args.frames / wall)
                    fps, share = learning_phase(run_dir, args.warmup)
                    learning.append(fps)
                    update_share.append(share)
                    if len(sb3_runs.get(n_envs, [])) < args.rounds:  # SB3 runs once per env count and round
                        code = SB3.format(algo=algo, frames=args.frames, warmup=args.warmup, n_envs=n_envs,
                                          log_every=args.log_every)
                        wall, out = run([sys.executable, "-c", code])
                        sb3_runs.setdefault(n_envs, []).append(
                            (args.frames / wall, json.loads(out.strip().splitlines()[-1])["learning_fps"]))
                sb3 = sb3_runs[n_envs]
                row = {
                    "algo": algo, "setting": setting, "frames": args.frames, "warmup": args.warmup,
                    "cc_fps": statistics.median(cc), "sb3_fps": statistics.median(s[0] for s in sb3),
                    "ratio": statistics.median(a / b[0] for a, b in zip(cc, sb3, strict=True)),
                    "learning_fps": statistics.median(learning),
                    "update_share": statistics.median(update_share),
                    "sb3_learning_fps": statistics.median(s[1] for s in sb3),
                    "update_only": update_only,
                    "sb3_update_only": sb3_update_only,
                }
                rows.append(row)
                print(f"{algo:<4} {setting:<10} cc_torchrl {row['cc_fps']:.1f}/s  SB3 {row['sb3_fps']:.1f}/s  "
                      f"ratio {row['ratio']:.2f}x  learning phase {row['learning_fps']:.1f}/s "
                      f"({row['update_share']:.0%} in updates)  "
                      f"update-only {update_only:.1f}/s (SB3 {sb3_update_only:.1f}/s)", flush=True)
    _report.write_results(args.json, rows, args.markdown, lambda: markdown(rows, args.rounds))


if __name__ == "__main__":
    main()
