"""Checkpoints in the run directory: one folder per checkpoint, written atomically, verified on load.

A checkpoint is ``checkpoints/frames_<N>/`` holding

- ``state.pt``: networks, optimizers, RNG, counters, the evaluation curve, the config
  (``torch.save``; read back with ``weights_only=True``, so a crafted file cannot run code);
- ``replay/``: the transitions the buffer holds -- only those, not its preallocated capacity
  (a tensordict memory map) -- with their priorities (prioritized replay), the writer's cursor
  and the sampler's generator (``replay.json``, ``rng/``);
- ``manifest.json``, written last: the size and SHA-256 of every other file.

Beside the newest ``keep`` checkpoints, ``checkpoints/best/`` holds the state of the evaluation with the
best mean return so far (:func:`save_best`): its ``state.pt`` and manifest, which also records that
evaluation's frames and return, and no replay buffer (it is for acting and evaluating, not resuming).

It is written under a temporary name, flushed to disk, and renamed into place, so a process
killed at any moment (SIGKILL included) leaves every earlier checkpoint complete and at most a
temporary folder, which the next save removes and :func:`latest_checkpoint` never returns. A
save that fails (a full disk) removes its temporary folder and leaves the earlier checkpoints
as they were. :func:`intact_checkpoint` checks each checkpoint against its manifest, newest
first, and returns the newest that matches, with the reasons the newer ones were skipped.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path

import torch
from tensordict import TensorDict

from cc_torchrl._words import one_line

__all__ = [
    "save_checkpoint", "latest_checkpoint", "intact_checkpoint", "verify_checkpoint", "load_checkpoint",
    "read_state", "save_best", "best_checkpoint", "read_manifest", "remove_best", "CheckpointDamaged",
    "CHECKPOINT_DIR", "BEST",
]

#: The folder of the run directory that holds the checkpoints.
CHECKPOINT_DIR = "checkpoints"
MANIFEST = "manifest.json"
#: The folder of ``checkpoints/`` that holds the best evaluation's state (:func:`save_best`).
BEST = "best"
_FORMAT = 2
_PREFIX = "frames_"
_TMP = ".tmp_"
_OLD = ".old_"


class CheckpointDamaged(ValueError):
    """A checkpoint whose files do not match its manifest (or that has none); the message says which file."""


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


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST)


# -- the replay buffer: held transitions only --------------------------------------------------


def _dump_replay(buffer, path: Path) -> None:
    """The transitions ``buffer`` holds (not its capacity), their priorities, cursor and generator."""
    path.mkdir()
    storage, sampler, writer = buffer.storage, buffer.sampler, buffer._writer
    held = len(storage)
    tree = getattr(sampler, "_sum_tree", None)
    meta = {"held": held, "capacity": int(storage.max_size), "writer": writer.state_dict(),
            "prioritized": tree is not None}
    if held:
        data = TensorDict({"transitions": storage._storage[:held]}, [held])
        if tree is not None:
            index = torch.arange(held)
            data["priority_sum"] = torch.as_tensor(sampler._sum_tree[index])
            data["priority_min"] = torch.as_tensor(sampler._min_tree[index])
        data.memmap(path / "data", copy_existing=True)  # a memory-mapped storage keeps its own files
    if tree is not None:
        value, index = sampler._max_priority
        meta["max_priority"] = None if value is None else [float(value), int(index)]
    if buffer._rng is not None:
        TensorDict({"state": buffer._rng.get_state()}, []).memmap(path / "rng")
    with open(path / "replay.json", "w") as f:
        json.dump(meta, f)


def _load_replay(buffer, path: Path) -> None:
    """Refill an empty ``buffer`` (built with the same settings) from :func:`_dump_replay`'s folder."""
    with open(path / "replay.json") as f:
        meta = json.load(f)
    storage, sampler = buffer.storage, buffer.sampler
    if meta["capacity"] != storage.max_size:
        raise CheckpointDamaged(f"{path} holds a buffer of capacity {meta['capacity']}, not {storage.max_size}")
    held = meta["held"]
    if held:
        data = TensorDict.load_memmap(path / "data")
        if data.batch_size != torch.Size([held]):
            raise CheckpointDamaged(f"{path / 'data'} holds {data.batch_size} transitions, not {held}")
        storage.set(torch.arange(held), data["transitions"].clone())
        if meta["prioritized"]:
            index = torch.arange(held)
            sampler._sum_tree[index] = data["priority_sum"].clone()
            sampler._min_tree[index] = data["priority_min"].clone()
    if meta.get("max_priority") is not None:
        value, index = meta["max_priority"]
        sampler._max_priority = (torch.tensor(value), torch.tensor(index))
    buffer._writer.load_state_dict(meta["writer"])
    if (path / "rng").exists():
        rng = torch.Generator()
        rng.set_state(TensorDict.load_memmap(path / "rng")["state"].clone())
        buffer.set_rng(rng)


# -- saving ------------------------------------------------------------------------------------


def _write(tmp: Path, frames: int, state: dict, replay_buffer, extra: dict) -> None:
    """``state.pt``, the buffer's transitions (unless ``replay_buffer`` is ``None``) and the manifest, into
    the new folder ``tmp``, flushed to disk; a write that raises removes ``tmp``."""
    try:
        tmp.mkdir()
        torch.save(state, tmp / "state.pt")
        if replay_buffer is not None:
            _dump_replay(replay_buffer, tmp / "replay")
        files = {str(p.relative_to(tmp)): {"bytes": p.stat().st_size, "sha256": _sha256(p)} for p in _files(tmp)}
        with open(tmp / MANIFEST, "w") as f:
            json.dump({"format": _FORMAT, "frames": frames, **extra, "files": files}, f, indent=1)
        _fsync_tree(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _put_in_place(root: Path, tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``; an existing ``final`` is displaced first and removed after."""
    if final.exists():
        old = root / f"{_OLD}{final.name}"
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(final)
    _fsync_dir(root)


def save_checkpoint(run_dir: Path, frames: int, state: dict, replay_buffer, *, keep: int = 2) -> Path:
    """Write ``state`` (``torch.save``), the replay buffer's held transitions and a manifest, atomically.

    Everything is written into a temporary folder, flushed, and renamed into place at the end,
    so a crash leaves either the complete checkpoint or none; a save that raises (a full disk)
    removes its temporary folder. Only the newest ``keep`` are kept (and the best, see :func:`save_best`).

    Examples:
        >>> import tempfile
        >>> from cc_torchrl.data import make_replay_buffer
        >>> run = Path(tempfile.mkdtemp())
        >>> rb = make_replay_buffer(size=10, batch_size=2)
        >>> _ = rb.extend(TensorDict({"x": torch.arange(4.0)}, [4]))
        >>> for frames in (100, 200, 300):
        ...     path = save_checkpoint(run, frames, {"frames": frames}, rb, keep=2)
        >>> [p.name for p in sorted((run / CHECKPOINT_DIR).iterdir())]
        ['frames_000000000200', 'frames_000000000300']
        >>> latest_checkpoint(run) == path, read_state(path)["frames"]
        (True, 300)
        >>> restored = make_replay_buffer(size=10, batch_size=2)
        >>> load_checkpoint(path, restored)["frames"], restored.storage._storage[: len(restored)]["x"].tolist()
        (300, [0.0, 1.0, 2.0, 3.0])
    """
    if keep < 1:
        raise ValueError(f"checkpoint.keep={keep!r} is not supported; expected an integer >= 1.")
    root = Path(run_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    _recover(root)
    final = root / f"{_PREFIX}{frames:012d}"
    tmp = root / f"{_TMP}{final.name}"
    _write(tmp, frames, state, replay_buffer, {})
    _put_in_place(root, tmp, final)  # the same frame count again: a stop right after a periodic checkpoint
    for stale in sorted(root.glob(f"{_PREFIX}*"))[:-keep]:
        shutil.rmtree(stale, ignore_errors=True)
    return final


def save_best(run_dir: Path, frames: int, eval_return: float, state: dict) -> Path:
    """Write ``state`` as ``checkpoints/best/`` -- the evaluation at ``frames`` whose mean return,
    ``eval_return``, is the best so far -- atomically, in place of the previous best.

    It holds ``state.pt`` and a manifest (which also records ``frames`` and ``eval_return``), no replay
    buffer; :func:`latest_checkpoint`, :func:`intact_checkpoint` and ``keep`` never count it.

    Examples:
        >>> import tempfile
        >>> run = Path(tempfile.mkdtemp())
        >>> best = save_best(run, 100, -500.0, {"frames": 100})
        >>> best = save_best(run, 300, -200.0, {"frames": 300})
        >>> best == best_checkpoint(run), read_manifest(best)["eval_return"], read_state(best)["frames"]
        (True, -200.0, 300)
        >>> verify_checkpoint(best); latest_checkpoint(run) is None
        True
    """
    root = Path(run_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    _recover(root)
    final, tmp = root / BEST, root / f"{_TMP}{BEST}"
    _write(tmp, frames, state, None, {"eval_return": float(eval_return)})
    _put_in_place(root, tmp, final)
    return final


def best_checkpoint(run_dir: Path) -> Path | None:
    """``checkpoints/best/`` if a run wrote one (its manifest exists), else ``None``; a save of it that was
    killed half-way leaves the previous best, which this returns."""
    root = Path(run_dir) / CHECKPOINT_DIR
    for path in (root / BEST, root / f"{_OLD}{BEST}"):
        if (path / MANIFEST).is_file():
            return path
    return None


def remove_best(run_dir: Path) -> None:
    """Remove ``checkpoints/best/`` (a new run in the directory: the best was an earlier run's)."""
    root = Path(run_dir) / CHECKPOINT_DIR
    for path in (root / BEST, root / f"{_OLD}{BEST}"):
        shutil.rmtree(path, ignore_errors=True)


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


# -- finding and verifying -----------------------------------------------------------------------


def _checkpoints(run_dir: Path) -> list[Path]:
    """Every checkpoint folder with a manifest, newest first (a displaced ``.old_`` one after its twin)."""
    root = Path(run_dir) / CHECKPOINT_DIR
    found = [p for p in [*root.glob(f"{_PREFIX}*"), *root.glob(f"{_OLD}{_PREFIX}*")] if (p / MANIFEST).exists()]
    found.sort(key=lambda p: (p.name.removeprefix(_OLD), not p.name.startswith(_OLD)), reverse=True)
    return found


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint folder (one whose manifest was written), or ``None``.

    Partial folders of a killed save are never returned; a complete checkpoint displaced by a
    save of the same frame count that was killed half-way is (``.old_`` prefix). The files
    are not checked against the manifest here: :func:`~cc_torchrl.trainers.checkpoint.intact_checkpoint`
    does that.
    """
    found = _checkpoints(run_dir)
    return found[0] if found else None


def read_manifest(path: Path) -> dict:
    """A checkpoint's manifest: ``format``, ``frames``, ``files`` (and ``eval_return`` for the best).

    Raises:
        ~cc_torchrl.trainers.checkpoint.CheckpointDamaged: the manifest is missing, unreadable or of
            another format.
    """
    try:
        with open(Path(path) / MANIFEST) as f:
            manifest = json.load(f)
        manifest["files"].items()
        int(manifest["frames"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise CheckpointDamaged(f"its {MANIFEST} is missing or unreadable ({type(err).__name__})") from None
    if manifest.get("format") != _FORMAT:
        raise CheckpointDamaged(f"its format is {manifest.get('format')!r}, expected {_FORMAT}")
    return manifest


def verify_checkpoint(path: Path) -> None:
    """Check every file of a checkpoint against its manifest: present, the same size, the same SHA-256.

    Raises:
        ~cc_torchrl.trainers.checkpoint.CheckpointDamaged: the first file that differs (or a missing or
            unreadable manifest).
    """
    path = Path(path)
    files = read_manifest(path)["files"]
    for name, expected in files.items():
        file = path / name
        if not file.is_file():
            raise CheckpointDamaged(f"{name} is missing")
        size = file.stat().st_size
        if size != expected["bytes"]:
            raise CheckpointDamaged(f"{name} is {size} bytes, expected {expected['bytes']}")
        if _sha256(file) != expected["sha256"]:
            raise CheckpointDamaged(f"{name} does not match its checksum")


def intact_checkpoint(run_dir: Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest checkpoint that matches its manifest, and ``(path, reason)`` for each newer one that did not.

    Examples:
        >>> import tempfile
        >>> from cc_torchrl.data import make_replay_buffer
        >>> run = Path(tempfile.mkdtemp())
        >>> rb = make_replay_buffer(size=10, batch_size=2)
        >>> old, new = (save_checkpoint(run, f, {"frames": f}, rb) for f in (100, 200))
        >>> with open(new / "state.pt", "r+b") as f:
        ...     _ = f.truncate(10)
        >>> path, skipped = intact_checkpoint(run)
        >>> path == old, [(p.name, reason) for p, reason in skipped]
        (True, [('frames_000000000200', 'state.pt is 10 bytes, expected ...')])
    """
    skipped = []
    for path in _checkpoints(run_dir):
        try:
            verify_checkpoint(path)
        except CheckpointDamaged as err:
            skipped.append((path, str(err)))
            continue
        return path, skipped
    return None, skipped


# -- loading -------------------------------------------------------------------------------------


def read_state(path: Path, map_location=None) -> dict:
    """A checkpoint's ``state.pt`` (without touching its replay buffer), tensors and plain values only.

    ``map_location``: where the tensors go (``torch.load``'s; ``"cpu"`` reads a CUDA run's checkpoint on
    a machine without one).

    Raises:
        ~cc_torchrl.trainers.checkpoint.CheckpointDamaged: the file is not one ``torch.save`` wrote from
            plain values and tensors.
    """
    try:
        return torch.load(Path(path) / "state.pt", weights_only=True, map_location=map_location)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as err:
        reason = one_line(err)[:200]
        raise CheckpointDamaged(f"state.pt does not load as plain tensors and values ({type(err).__name__}: "
                                f"{reason})") from None


def load_checkpoint(path: Path, replay_buffer) -> dict:
    """Load a checkpoint's state and refill the (empty) ``replay_buffer`` from it."""
    state = read_state(path)
    _load_replay(replay_buffer, Path(path) / "replay")
    return state
