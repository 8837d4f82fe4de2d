"""Replay memory: bytes the pipeline's buffer holds per transition against the raw tensor bytes.

Fills the buffer ``cc-train`` builds (``make_replay_buffer``, the keys the loop stores) with
HalfCheetah-v5-shaped transitions and compares the storage's bytes with the bytes of the
transition fields themselves (observation, next observation, action, reward and the three
flags). With ``--checkpoint`` it measures instead the replay part of a checkpoint: TorchRL's
``dumps`` (the whole preallocated capacity: what checkpoints held before) against
:func:`~cc_torchrl.trainers.checkpoint.save_checkpoint` (the transitions held), for the default
Pendulum run (8,000 frames) and a long one, in the default 1M-transition buffer. Run from the
repository root::

    python -m benchmarks.replay_memory                    # 1M transitions, uniform and prioritized
    python -m benchmarks.replay_memory --checkpoint       # checkpoint bytes, short and long runs
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from benchmarks import _report
from cc_torchrl.data import make_replay_buffer

OBS_DIM, ACT_DIM = 17, 6


def chunk(n: int, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> TensorDict:
    """``n`` transitions with exactly the entries the training loop stores."""
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim),
            "next": {
                "observation": torch.randn(n, obs_dim),
                "reward": torch.randn(n, 1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def raw_bytes_per_transition() -> int:
    one = chunk(1)
    return sum(t.numel() * t.element_size() for t in one.values(True, True))


def _bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def checkpoint_sizes(capacity: int, runs: dict[str, int], obs_dim: int, act_dim: int) -> list[dict]:
    """Replay bytes on disk of TorchRL's ``dumps`` and of ``save_checkpoint``, per run length."""
    from cc_torchrl.trainers.checkpoint import save_checkpoint

    rows = []
    for name, frames in runs.items():
        for kind in ("uniform", "prioritized"):
            buffer = make_replay_buffer(kind, size=capacity, batch_size=256, seed=0)
            for start in range(0, frames, 100_000):
                buffer.extend(chunk(min(100_000, frames - start), obs_dim, act_dim))
            root = Path(tempfile.mkdtemp())
            try:
                t0 = time.perf_counter()
                buffer.dumps(root / "dumps")
                t_dumps = time.perf_counter() - t0
                t0 = time.perf_counter()
                path = save_checkpoint(root / "run", frames, {"frames": frames}, buffer)
                t_ckpt = time.perf_counter() - t0
                before, after = _bytes(root / "dumps"), _bytes(path / "replay")
            finally:
                shutil.rmtree(root, ignore_errors=True)
            rows.append({"run": name, "frames": frames, "kind": kind, "capacity": capacity,
                         "dumps_MB": before / 1e6, "checkpoint_MB": after / 1e6,
                         "dumps_s": t_dumps, "checkpoint_s": t_ckpt})
            print(f"{name:<6} {frames:>8} frames {kind:<12} TorchRL dumps {before / 1e6:9.2f} MB ({t_dumps:.1f} s)"
                  f"  ->  checkpoint replay {after / 1e6:9.3f} MB ({t_ckpt:.1f} s)")
            del buffer
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.replay_memory", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1_000_000)
    parser.add_argument("--json", default=None)
    parser.add_argument("--checkpoint", action="store_true", help="measure checkpoint bytes instead")
    parser.add_argument("--short", type=int, default=8_000, help="frames of the short run (--checkpoint)")
    parser.add_argument("--long", type=int, default=200_000, help="frames of the long run (--checkpoint)")
    args = _report.parse_args(parser, argv)
    for name in ("size", "short", "long"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)}: expected a number of transitions >= 1")
    if args.checkpoint:  # Pendulum-v1: 3 observation dimensions, 1 action
        rows = checkpoint_sizes(args.size, {"short": args.short, "long": args.long}, obs_dim=3, act_dim=1)
        _report.write_results(args.json, rows)
        return
    raw = raw_bytes_per_transition() * args.size
    rows = []
    for kind in ("uniform", "prioritized"):
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        buffer = make_replay_buffer(kind, size=args.size, batch_size=256)
        for start in range(0, args.size, 100_000):
            buffer.extend(chunk(min(100_000, args.size - start)))
        stored = sum(t.numel() * t.element_size() for t in buffer.storage._storage.values(True, True))
        sampler = getattr(buffer.sampler, "_sum_tree", None)
        tree = 2 * 4 * args.size if sampler is not None else 0  # sum and min trees, float32 (approximate)
        rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        row = {"kind": kind, "transitions": len(buffer), "raw_MB": raw / 1e6, "storage_MB": stored / 1e6,
               "priority_trees_MB": tree / 1e6, "ratio": (stored + tree) / raw,
               "peak_rss_growth_MB": (rss_after - rss_before) / 1e6}
        rows.append(row)
        print(f"{kind:<12} {len(buffer)} transitions: raw {raw / 1e6:.0f} MB, storage {stored / 1e6:.0f} MB, "
              f"priority trees ~{tree / 1e6:.0f} MB -> {row['ratio']:.2f}x raw "
              f"(peak RSS grew {row['peak_rss_growth_MB']:.0f} MB)")
        del buffer
    _report.write_results(args.json, rows)


if __name__ == "__main__":
    main()
