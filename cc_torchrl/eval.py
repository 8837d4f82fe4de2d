"""``cc-eval``: evaluate, film or export a trained run's policy (also ``python -m cc_torchrl.eval``).

Examples::

    cc-eval outputs/<date>/<time>                       # 10 deterministic episodes of the newest checkpoint
    cc-eval outputs/<date>/<time> --checkpoint best --episodes 20 --seed 1
    cc-eval outputs/<date>/<time> --episodes 3 --video  # and an MP4 per episode (pip install 'cc_torchrl[video]')
    cc-eval outputs/<date>/<time> --export policy.pt2   # the policy as a torch.export program (.onnx: ONNX)

It prints the mean, standard deviation, minimum and maximum of the episodes' returns and lengths
and writes ``RUN_DIR/eval/eval.json`` (each episode's return and length, the checkpoint, its frames,
the seed) and, with ``--video``, ``RUN_DIR/eval/episode_<i>.mp4``. The returns are in the run's own
reward units (``env.reward_scale`` applied), as its learning curve's; the episodes are those of the
run's evaluation environment, seeded ``--seed`` (by default the run's evaluation seed, its
``seed + 10000``). ``--export`` writes the program and evaluates nothing.

Exit status: 0 when done; 2 with one line naming the value and what was expected for a run directory
without a checkpoint, a damaged checkpoint, ``--checkpoint best`` where no evaluation ran, a task that
cannot render (MuJoCo without ``MUJOCO_GL=egl`` or ``osmesa``; a missing extra), ``--episodes 0``, an
output that cannot be written; nothing half-written is left.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from cc_torchrl._words import one_line
from cc_torchrl.exits import EXIT_USER_ERROR  # a user error's status, as cc-train's and cc-report's

__all__ = ["main", "command", "EvalError"]


class EvalError(ValueError):
    """A command line cc-eval cannot carry out; one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise EvalError(f"{message}; expected the options of cc-eval --help.")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cc-eval", description="Evaluate, film or export a trained run's policy (cc-train's run "
                     "directory); the returns, lengths and videos go to RUN_DIR/eval/.",
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="Exit status: 0 done, 2 a bad run directory, checkpoint, option or output (one line).")
    parser.add_argument("run_dir", metavar="RUN_DIR", help="the run directory (cc-train's hydra.run.dir)")
    parser.add_argument("--checkpoint", default="last", metavar="best|last|PATH",
                        help="the newest intact checkpoint (last, the default), the best evaluation's, or a folder")
    parser.add_argument("--episodes", type=int, default=10, metavar="N", help="deterministic episodes (default 10)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="the environment's seed (default: the run's evaluation seed, its seed + 10000)")
    parser.add_argument("--video", action="store_true", help="write an MP4 per episode into RUN_DIR/eval/")
    parser.add_argument("--video-episodes", type=int, default=None, metavar="K",
                        help="with --video, film the first K episodes only (default: all)")
    parser.add_argument("--export", default=None, metavar="PATH",
                        help="write the policy as a torch.export program (.pt2) or ONNX model (.onnx), and exit")
    parser.add_argument("--device", default="cpu", help="where the policy runs: cpu (the default), cuda, cuda:N, auto")
    return parser


def _check_args(args: argparse.Namespace) -> None:
    if args.episodes < 1:
        raise EvalError(f"--episodes={args.episodes} is not supported; expected an integer >= 1.")
    if args.video_episodes is not None:
        if not args.video:
            raise EvalError(f"--video-episodes={args.video_episodes} without --video; expected --video with it.")
        if not 1 <= args.video_episodes <= args.episodes:
            raise EvalError(f"--video-episodes={args.video_episodes} is not supported; expected an integer from 1 "
                            f"to --episodes={args.episodes}.")
    if args.seed is not None and args.seed < 0:
        raise EvalError(f"--seed={args.seed} is not supported; expected an integer >= 0.")


def _writable_parent(path: Path, what: str) -> None:
    import os

    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise EvalError(f"{what}={str(path)!r} is a directory; expected a file path.")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise EvalError(f"{what}={str(path)!r} cannot be written (its directory {str(parent)!r} does not exist or is "
                        "not writable); expected a path in a writable directory.")


def _stats(values: list[float]) -> tuple[float, float, float, float]:
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    return mean, std, min(values), max(values)


def _evaluate(args: argparse.Namespace) -> int:
    from cc_torchrl.console import quiet_dependencies

    quiet_dependencies()

    import torch
    from tqdm import tqdm

    from cc_torchrl.agent import AgentError, load_agent
    from cc_torchrl.trainers.evaluation import run_episodes
    from cc_torchrl.trainers.outputs import write_json
    from cc_torchrl.video import VideoError

    from cc_torchrl.configs.devices import device_problem, resolve_device

    problem = device_problem(args.device)
    if problem is not None:
        raise EvalError(f"--device={args.device!r} is not supported ({problem}); expected auto, cpu or an existing "
                        "device.")
    try:
        agent = load_agent(args.run_dir, args.checkpoint, device=resolve_device(args.device))
    except AgentError as err:
        raise EvalError(str(err)) from None
    run_dir, cfg = Path(args.run_dir), agent.config
    name = agent.checkpoint.name
    print(f"cc-eval: {cfg.loss.name} on {cfg.env.name}, checkpoint {name} ({agent.frames} frames)", flush=True)

    if args.export is not None:
        out = Path(args.export)
        _writable_parent(out, "--export")
        try:
            agent.export(out)
        except AgentError as err:
            raise EvalError(str(err)) from None
        except OSError as err:
            raise EvalError(f"--export={str(out)!r} cannot be written ({type(err).__name__}: {err.strerror or err}); "
                            "expected a path in a writable directory.") from None
        print(f"cc-eval: wrote {out}: observation [B, {agent.observation_dim}] -> action [B, {agent.action_dim}] "
              "(torch.export.load(path).module())" if out.suffix != ".onnx" else f"cc-eval: wrote {out} (ONNX)")
        return 0

    seed = int(cfg.seed) + 10_000 if args.seed is None else args.seed
    filmed = (args.video_episodes or args.episodes) if args.video else 0
    out_dir = run_dir / "eval"
    recorder = None
    if filmed:
        from cc_torchrl.video import EpisodeRecorder, check_video

        try:
            frame_shape = check_video(cfg.env.name, "--video")
        except VideoError as err:
            raise EvalError(str(err)) from None
        env = agent.make_env(seed=seed, render_mode="rgb_array")
        recorder = EpisodeRecorder(env, frame_shape)
    else:
        env = agent.make_env(seed=seed)
    try:
        out_dir.mkdir(exist_ok=True)
    except OSError as err:
        raise EvalError(f"RUN_DIR={args.run_dir!r}: {out_dir} cannot be created ({err.strerror or err}); expected a "
                        "writable run directory.") from None
    videos = [out_dir / f"episode_{i:03d}.mp4" for i in range(filmed)]
    if filmed:  # an earlier evaluation's films, which these replace
        for stale in out_dir.glob("episode_*.mp4"):
            stale.unlink(missing_ok=True)

    bar = tqdm(total=args.episodes, desc="cc-eval", unit="episode", disable=None, file=sys.stderr)

    def around(i):
        bar.update(1) if i else None
        return recorder.recording(videos[i]) if i < filmed else None

    try:
        episodes = run_episodes(env, agent.policy, args.episodes, agent.max_episode_steps, around=around)
    except OSError as err:
        raise EvalError(f"a video in {out_dir} cannot be written ({err.strerror or err}); expected a writable run "
                        "directory.") from None
    finally:
        bar.update(bar.total - bar.n)
        bar.close()
        env.close()
    returns, lengths = [r for r, _ in episodes], [n for _, n in episodes]
    r_mean, r_std, r_min, r_max = _stats(returns)
    l_mean, l_std, l_min, l_max = _stats([float(n) for n in lengths])
    episodes_text = f"{args.episodes} episode{'s' if args.episodes != 1 else ''}"
    print(f"return  mean {r_mean:.2f}  std {r_std:.2f}  min {r_min:.2f}  max {r_max:.2f}  ({episodes_text}, seed {seed})")
    print(f"length  mean {l_mean:.1f}  std {l_std:.1f}  min {l_min:.0f}  max {l_max:.0f}")
    record = {
        "run_dir": str(run_dir), "checkpoint": str(agent.checkpoint), "frames": agent.frames,
        "loss": cfg.loss.name, "env": cfg.env.name, "seed": seed, "episodes": args.episodes,
        "returns": returns, "lengths": lengths,
        "return_mean": r_mean, "return_std": r_std, "return_min": r_min, "return_max": r_max,
        "length_mean": l_mean, "length_std": l_std, "length_min": l_min, "length_max": l_max,
        "videos": [str(p.name) for p in videos], "torch": torch.__version__,
    }
    try:
        write_json(out_dir / "eval.json", record)
    except OSError as err:
        raise EvalError(f"{out_dir / 'eval.json'} cannot be written ({err.strerror or err}); expected a writable run "
                        "directory.") from None
    also = f" and {len(videos)} video{'s' if len(videos) != 1 else ''}" if videos else ""
    print(f"cc-eval: wrote {out_dir / 'eval.json'}{also}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``cc-eval``: returns the exit status (0, or 2 after one line on stderr); the console script exits with it."""
    try:
        args = _parser().parse_args(argv)
        _check_args(args)
        return _evaluate(args)
    except EvalError as err:
        print(f"cc-eval: error: {one_line(err)}", file=sys.stderr, flush=True)
        return EXIT_USER_ERROR


def command() -> None:
    """The ``cc-eval`` console script: :func:`main`, then the process ends at once with its status, without the
    interpreter's tear-down of torch and TorchRL (:func:`~cc_torchrl.trainers.signals.end_after`)."""
    from cc_torchrl.trainers.signals import end_after

    end_after(main)


if __name__ == "__main__":
    command()
