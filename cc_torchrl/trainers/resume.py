"""Resuming a run: the newest intact checkpoint, and what a resumed run may change."""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from cc_torchrl.configs.schema import ConfigError
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, CheckpointDamaged, intact_checkpoint, read_state

__all__ = ["resume_point", "check_resume", "check_frames_left"]

log = logging.getLogger("cc_torchrl")


#: Groups a resumed run must share with its checkpoint: they define the networks, the
#: optimizers' and the buffer's state, and the data; everything else may change on resume.
_RESUME_GROUPS = ("loss", "network", "env", "replay", "target_updater", "optim", "seed")
_RESUME_FREE = frozenset({"env.default_frames"})


def _flatten(node, prefix: str) -> dict:
    if isinstance(node, dict):
        out = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}.{key}"))
        return out
    return {prefix: node}


def check_resume(saved: dict, cfg: DictConfig, path: Path) -> None:
    now = OmegaConf.to_container(cfg, resolve=True)
    for group in _RESUME_GROUPS:
        old, new = _flatten(saved.get(group), group), _flatten(now.get(group), group)
        for key in sorted(set(old) | set(new)):
            if key not in _RESUME_FREE and old.get(key) != new.get(key):
                raise ConfigError(
                    f"resume=true with {key}={new.get(key)!r}, but {path} was trained with {key}={old.get(key)!r}; "
                    "expected the same value (on resume only the collector, eval, logger, checkpoint, health, "
                    "device and compile settings may change)."
                )


def resume_point(cfg: DictConfig, run_dir: Path) -> tuple[Path, dict]:
    """The newest intact checkpoint and its state; the damaged newer ones are named in a warning."""
    path, skipped = intact_checkpoint(run_dir)
    for bad, reason in skipped:
        older = f"falling back to the older {path}" if path is not None else "no older checkpoint is intact"
        log.warning("checkpoint %s is damaged (%s): %s", bad, reason, older)
    if path is None:
        where = run_dir / CHECKPOINT_DIR
        if skipped:
            bad, reason = skipped[0]
            raise ConfigError(
                f"resume=true but no checkpoint in {where} is intact (the newest, {bad.name}: {reason}); expected a "
                "checkpoint that matches its manifest (or resume=false to start over)."
            )
        raise ConfigError(
            f"resume=true but {where} holds no checkpoint to resume from; expected the hydra.run.dir of a run that "
            "wrote one (or resume=false)."
        )
    try:
        state = read_state(path)
    except CheckpointDamaged as err:
        raise ConfigError(f"resume=true but {path} cannot be read ({err}); expected a checkpoint cc-train "
                          "wrote (or resume=false to start over).") from None
    return path, state


def check_frames_left(cfg: DictConfig, total: int, frames: int) -> None:
    """A resumed run must reach ``total`` in whole batches (the batch size may change on resume)."""
    fpb = cfg.collector.frames_per_batch
    if total > frames and (total - frames) % fpb:
        key = "collector.total_frames" if cfg.collector.total_frames is not None else "env.default_frames"
        raise ConfigError(
            f"{key}={total} leaves {total - frames} frames after the checkpoint's {frames}, which "
            f"collector.frames_per_batch={fpb} does not divide; expected a budget of {frames} plus a multiple of {fpb}."
        )
