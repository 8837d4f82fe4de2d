"""Resuming a run: the newest intact checkpoint, and what a resumed run may change."""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from cc_torchrl._dotted import flatten
from cc_torchrl.configs.errors import ConfigError
# defined beside the configs, where cc-train --help reads them without importing torch
from cc_torchrl.configs.resume_keys import RESUME_FREE, free_text, is_free
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, CheckpointDamaged, intact_checkpoint, read_state

__all__ = ["resume_point", "check_resume", "check_frames_left", "resumed_config"]

log = logging.getLogger("cc_torchrl")


#: what a resume may change, in words, for the error messages
_FREE_TEXT = free_text()


def check_resume(saved: dict, cfg: DictConfig, path: Path) -> None:
    """Refuse a config that differs from the checkpoint's in a key a resume may not change.

    Raises:
        ConfigError: one line naming the key, both values and what may change.
    """
    if not saved:
        return
    old, new = flatten(saved), flatten(OmegaConf.to_container(cfg, resolve=True))
    for key in sorted(set(old) | set(new)):
        if not is_free(key) and old.get(key) != new.get(key):
            raise ConfigError(
                f"resume=true with {key}={new.get(key)!r}, but {path} was trained with {key}={old.get(key)!r}; "
                f"expected the same value ({_FREE_TEXT})."
            )


def _override_keys(overrides: list[str], composed: dict) -> list[tuple[str, str]]:
    """``(override, key)`` for every leaf an override names: the key itself, or every leaf of the group it selects."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    out = []
    for override in OverridesParser.create().parse_overrides(overrides):
        key = override.key_or_group
        if override.is_delete() or key == "resume" or key.startswith("hydra"):
            continue
        leaves = [k for k in composed if k == key or k.startswith(key + ".")]
        out += [(override.input_line, leaf) for leaf in leaves]
    return out


def resumed_config(saved: dict, cfg: DictConfig, overrides: list[str], defaults: DictConfig, path: Path
                   ) -> tuple[DictConfig, dict[str, tuple]]:
    """The config a resumed run trains with: the checkpoint's (``saved``), with the keys the
    ``overrides`` given now change applied where :func:`is_free` allows it.

    Args:
        saved: the checkpoint's config (a plain, resolved dict).
        cfg: the config composed now (the defaults with ``overrides``).
        overrides: the overrides given now (``resume=true`` and ``hydra.*`` are ignored).
        defaults: the config composed without overrides: a key whose composed value differs from it
            was changed by an override (a preset, ``experiment=...``, changes many).
        path: the checkpoint, named in the errors.

    Returns:
        The config, and ``{key: (saved value, new value)}`` for every change applied.

    Raises:
        ConfigError: an override changes a key the checkpoint fixes (the first, in key order).
    """
    now = flatten(OmegaConf.to_container(cfg, resolve=True))
    base = flatten(OmegaConf.to_container(defaults, resolve=True))
    old = flatten(saved)
    named = _override_keys(overrides, now)
    culprit = {key: line for line, key in named}
    keys = {key for key in now if key in base and now[key] != base[key]} | set(culprit)
    keys = {key for key in keys if not key.startswith("resume")}
    missing = object()
    applied = {}
    for key in sorted(keys, key=lambda k: (not k.endswith(".name"), k)):  # a group's choice first
        before, after = old.get(key, missing), now.get(key, missing)
        if before == after or after is missing:
            continue
        if not is_free(key):
            given = culprit.get(key) or next((line for line, k in named if k.split(".")[0] == key.split(".")[0]),
                                             None) or " ".join(o for o in overrides if not o.startswith("resume"))
            was = "not set" if before is missing else repr(before)
            raise ConfigError(
                f"resume=true but {given} sets {key}={after!r}, and {path} was trained with {key}={was}; expected "
                f"no change to it ({_FREE_TEXT}; resume=false, or another hydra.run.dir, to start over)."
            )
        applied[key] = (None if before is missing else before, after)
    merged = OmegaConf.create(saved)
    for key, (_, after) in applied.items():
        OmegaConf.update(merged, key, after, force_add=True)
    OmegaConf.update(merged, "resume", True, force_add=True)
    OmegaConf.set_struct(merged, True)
    return merged, applied


def resume_point(cfg: DictConfig, run_dir: Path, *, warn: bool = True) -> tuple[Path, dict]:
    """The newest intact checkpoint and its state; the damaged newer ones are named in a warning
    (unless ``warn=False``: cc-train reads the run's config from it before the loop reads it again)."""
    path, skipped = intact_checkpoint(run_dir)
    for bad, reason in skipped if warn else ():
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
