"""Replay memory: bytes the pipeline's buffer holds per transition against the raw tensor bytes.

Fills the buffer ``cc-train`` builds (``make_replay_buffer``, the keys the loop stores) with
HalfCheetah-v5-shaped transitions and compares the storage's bytes with the bytes of the
transition fields themselves (observation, next observation, action, reward and the three
flags). Run from the repository root::

    python -m benchmarks.replay_memory                    # 1M transitions, uniform and prioritized
"""

from __future__ import annotations

import argparse
import resource

import torch
from tensordict import TensorDict

from benchmarks import _report
from cc_torchrl.data import make_replay_buffer

OBS_DIM, ACT_DIM = 17, 6


def chunk(n: int) -> TensorDict:
    """``n`` transitions with exactly the entries the training loop stores."""
    return TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM),
            "action": torch.rand(n, ACT_DIM),
            "next": {
                "observation": torch.randn(n, OBS_DIM),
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1_000_000)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    raw = raw_bytes_per_transition() * args.size
    rows = []
    for kind in ("uniform", "prioritized"):
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        buffer = make_replay_buffer(kind, size=args.size, batch_size=256)
        for _ in range(args.size // 100_000):
            buffer.extend(chunk(100_000))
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
