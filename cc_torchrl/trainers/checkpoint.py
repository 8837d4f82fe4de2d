"""Checkpoints in the run directory: one folder per checkpoint, written atomically."""

from __future__ import annotations

import shutil
from pathlib import Path

import torch

__all__ = ["save_checkpoint", "latest_checkpoint", "load_checkpoint", "CHECKPOINT_DIR"]

CHECKPOINT_DIR = "checkpoints"
_PREFIX = "frames_"


def save_checkpoint(run_dir: Path, frames: int, state: dict, replay_buffer, *, keep: int = 2) -> Path:
    """Write ``state`` (``torch.save``) and the replay buffer (TorchRL's ``dumps``).

    Everything is written into a temporary folder that is renamed into place at the end, so a
    crash leaves either the complete checkpoint or none. Only the newest ``keep`` are kept.
    """
    root = Path(run_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"{_PREFIX}{frames:012d}"
    tmp = root / f".tmp_{final.name}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save(state, tmp / "state.pt")
    replay_buffer.dumps(tmp / "replay_buffer")
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    for old in sorted(root.glob(f"{_PREFIX}*"))[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint folder, or ``None``."""
    root = Path(run_dir) / CHECKPOINT_DIR
    found = sorted(p for p in root.glob(f"{_PREFIX}*") if (p / "state.pt").exists())
    return found[-1] if found else None


def load_checkpoint(path: Path, replay_buffer) -> dict:
    """Load a checkpoint's state and refill ``replay_buffer`` from it."""
    state = torch.load(Path(path) / "state.pt", weights_only=False)
    replay_buffer.loads(Path(path) / "replay_buffer")
    return state
