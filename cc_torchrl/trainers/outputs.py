"""What a run writes besides checkpoints: the logger, ``summary.json``, the learning curve, and the
``OSError`` of a write turned into one line."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
from pathlib import Path

from omegaconf import DictConfig

from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.trainers.faults import OutputError

__all__ = ["check_logger", "check_video_logger", "takes_videos", "make_logger", "write_json", "plot_curve",
           "trim_csv_logs", "writing", "segment_summary"]


_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger(name: str) -> None:
    package = _LOGGER_PACKAGES.get(name)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ConfigError(f"logger={name} needs the {package} package: pip install 'cc_torchrl[{name}]'.")


def takes_videos(name: str) -> bool:
    """Whether the logger ``name`` takes videos (TorchRL's ``log_video``: TensorBoard, W&B); the CSV logger's
    videos are the MP4 files under ``videos/``."""
    return name in ("tensorboard", "wandb")


def check_video_logger(name: str) -> None:
    """``eval.video=true`` with a logger that takes videos: TorchRL hands them to TensorBoard and W&B through
    moviepy (TensorBoard's writer through ``moviepy.editor``, which moviepy 2 removed)."""
    if not takes_videos(name):
        return
    if importlib.util.find_spec("moviepy") is None or (
            name == "tensorboard" and importlib.util.find_spec("moviepy.editor") is None):
        version = "moviepy<2" if name == "tensorboard" else "moviepy"
        raise ConfigError(f"eval.video=true with logger={name} hands each video to {name} through {version}, which "
                          f"is not installed; expected it installed (pip install '{version}'), or logger=csv (the MP4 "
                          "files under videos/ only).")


def make_logger(cfg: DictConfig, run_dir: Path):
    name = cfg.logger.name
    if name == "none":
        return None
    if name == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name="logs", log_dir=str(run_dir))
    if name == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="logs", log_dir=str(run_dir))
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(
        exp_name=run_dir.name, save_dir=str(run_dir), project=cfg.logger.project, offline=cfg.logger.mode == "offline"
    )


def _row_step(line: str) -> int | None:
    """The step of a CSV row, or ``None`` for a row cut short (by a full disk, or a kill mid-write)."""
    try:
        return int(float(line.split(",", 1)[0]))
    except ValueError:
        return None


def trim_csv_logs(log_dir: Path, frames: int) -> None:
    """Drop the CSV rows logged after ``frames`` (by a run killed after its last checkpoint), and any
    row cut short."""
    for path in log_dir.rglob("*.csv"):
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if line.endswith("\n") and _row_step(line) is not None
                and _row_step(line) <= frames]
        if len(kept) != len(lines):
            tmp = path.with_suffix(".csv.tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, path)


def _strict(value):
    """NaN and infinities as ``null``: strict JSON, readable by any tool."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(_strict(data), f, indent=2, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def plot_curve(path: Path, curve: list[tuple[int, float, float]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    if curve:
        frames, means, stds = zip(*curve, strict=True)
        ax.plot(frames, means, marker="o")
        ax.fill_between(frames, [m - s for m, s in zip(means, stds, strict=True)],
                        [m + s for m, s in zip(means, stds, strict=True)], alpha=0.2)
    ax.set_xlabel("environment frames")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


@contextlib.contextmanager
def writing(what: str, last_ckpt: dict):
    """Turn an ``OSError`` while writing ``what`` into an :class:`OutputError` (one line)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as err:
        raise OutputError(what, err, last_ckpt["path"]) from err


def segment_summary(segments: list[dict]) -> dict:
    """The run's wall time, frames/s and seconds of each step of the loop, summed over its segments.

    A segment from a checkpoint written before the steps were timed adds its wall time only.
    """
    wall = sum(s["wall_time_s"] for s in segments)
    frames = sum(s["to_frames"] - s["from_frames"] for s in segments)
    phases: dict[str, float] = {}
    for segment in segments:
        for phase, seconds in segment.get("phase_seconds", {}).items():
            phases[phase] = phases.get(phase, 0.0) + seconds
    return {"wall_time_s": round(wall, 3), "fps": round(frames / wall, 2) if wall > 0 else None,
            "phase_seconds": {phase: round(seconds, 3) for phase, seconds in phases.items()}}
