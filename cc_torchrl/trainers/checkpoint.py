"""Checkpoints in the run directory: one folder per checkpoint, written atomically.

A checkpoint is ``checkpoints/frames_<N>/`` holding ``state.pt`` (networks, optimizers, RNG,
counters, the evaluation curve, the config) and ``replay_buffer/`` (TorchRL's ``dumps``: the
storage, the sampler's priorities and the writer's cursor). It is written under a temporary
name, flushed to disk, and renamed into place, so a process killed at any moment (SIGKILL
included) leaves every earlier checkpoint complete and at most a temporary folder, which the
next save removes and :func:`latest_checkpoint` never returns.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import torch

__all__ = ["save_checkpoint", "latest_checkpoint", "load_checkpoint", "read_state", "CHECKPOINT_DIR"]

#: The folder of the run directory that holds the checkpoints.
CHECKPOINT_DIR = "checkpoints"
_PREFIX = "frames_"
_TMP = ".tmp_"
_OLD = ".old_"


def _fsync_tree(path: Path) -> None:
    """Flush every file under ``path`` (and the folders themselves) to disk."""
    for folder, _, files in os.walk(path):
        for name in files:
            with open(os.path.join(folder, name), "rb") as f:
                os.fsync(f.fileno())
        _fsync_dir(Path(folder))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(run_dir: Path, frames: int, state: dict, replay_buffer, *, keep: int = 2) -> Path:
    """Write ``state`` (``torch.save``) and the replay buffer (TorchRL's ``dumps``), atomically.

    Everything is written into a temporary folder, flushed, and renamed into place at the end,
    so a crash leaves either the complete checkpoint or none. Only the newest ``keep`` are kept.

    Examples:
        >>> import tempfile
        >>> from cc_torchrl.data import make_replay_buffer
        >>> from tensordict import TensorDict
        >>> run = Path(tempfile.mkdtemp())
        >>> rb = make_replay_buffer(size=10, batch_size=2)
        >>> _ = rb.extend(TensorDict({"x": torch.arange(4.0)}, [4]))
        >>> for frames in (100, 200, 300):
        ...     path = save_checkpoint(run, frames, {"frames": frames}, rb, keep=2)
        >>> [p.name for p in sorted((run / CHECKPOINT_DIR).iterdir())]
        ['frames_000000000200', 'frames_000000000300']
        >>> latest_checkpoint(run) == path, read_state(path)["frames"]
        (True, 300)
    """
    if keep < 1:
        raise ValueError(f"checkpoint.keep={keep!r} is not supported; expected an integer >= 1.")
    root = Path(run_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    _recover(root)
    final = root / f"{_PREFIX}{frames:012d}"
    tmp = root / f"{_TMP}{final.name}"
    tmp.mkdir()
    torch.save(state, tmp / "state.pt")
    replay_buffer.dumps(tmp / "replay_buffer")
    _fsync_tree(tmp)
    if final.exists():  # the same frame count again (a stop right after a periodic checkpoint)
        old = root / f"{_OLD}{final.name}"
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(final)
    _fsync_dir(root)
    for stale in sorted(root.glob(f"{_PREFIX}*"))[:-keep]:
        shutil.rmtree(stale, ignore_errors=True)
    return final


def _recover(root: Path) -> None:
    """Tidy up after a process killed mid-save: drop partial folders, put a displaced one back."""
    for tmp in root.glob(f"{_TMP}*"):
        shutil.rmtree(tmp, ignore_errors=True)
    for old in root.glob(f"{_OLD}*"):
        final = root / old.name.removeprefix(_OLD)
        if final.exists():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.rename(final)


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint folder, or ``None``.

    Partial folders of a killed save are never returned; a complete checkpoint displaced by a
    save of the same frame count that was killed half-way is (``.old_`` prefix).
    """
    root = Path(run_dir) / CHECKPOINT_DIR
    found = [p for p in [*root.glob(f"{_PREFIX}*"), *root.glob(f"{_OLD}{_PREFIX}*")] if (p / "state.pt").exists()]
    found.sort(key=lambda p: (p.name.removeprefix(_OLD), not p.name.startswith(_OLD)))
    return found[-1] if found else None


def read_state(path: Path) -> dict:
    """A checkpoint's ``state.pt`` (without touching its replay buffer)."""
    return torch.load(Path(path) / "state.pt", weights_only=False)


def load_checkpoint(path: Path, replay_buffer) -> dict:
    """Load a checkpoint's state and refill ``replay_buffer`` from it."""
    state = read_state(path)
    replay_buffer.loads(Path(path) / "replay_buffer")
    return state
