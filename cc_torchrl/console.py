"""A quiet console for ``cc-train``: the dependencies' messages that tell a user nothing, filtered where
they are emitted.

- TorchRL's own logger (``torchrl``, colored, on its own handler) reports every buffer it builds
  at INFO; it is set to WARNING, in this process and, through ``RL_LOGGING_LEVEL`` (TorchRL's own
  setting), in the worker processes started from it. A ``RL_LOGGING_LEVEL`` set by the user wins.
- Python warnings listed in :data:`QUIET_WARNINGS` are ignored by filters that match their message
  only (none at present: the multi-process collectors' weight-sharing warning is answered by
  choosing the scheme, in :func:`cc_torchrl.data.make_collector`).
- MuJoCo's compiler warning about ``settotalmass`` in gymnasium's own model files (HalfCheetah)
  is dropped by MuJoCo's warning callback (:func:`quiet_mujoco`), which also keeps MuJoCo from
  writing ``MUJOCO_LOG.TXT`` into the current directory; every other MuJoCo warning goes to the
  ``cc_torchrl`` logger.
"""

from __future__ import annotations

import logging
import os
import warnings

from cc_torchrl._words import one_line

__all__ = ["quiet_dependencies", "quiet_mujoco", "QUIET_WARNINGS", "QUIET_MUJOCO_WARNINGS"]

log = logging.getLogger("cc_torchrl")

#: ``(category, message regex)`` of the Python warnings ``cc-train`` ignores
QUIET_WARNINGS: tuple[tuple[type[Warning], str], ...] = ()

#: the start of the MuJoCo warnings dropped (they concern gymnasium's model files, not the user's)
QUIET_MUJOCO_WARNINGS: tuple[str, ...] = ("compiler attribute 'settotalmass' is deprecated",)

_mujoco_quiet = False


def _mujoco_warning(message: str) -> None:
    if not message.startswith(QUIET_MUJOCO_WARNINGS):
        log.warning("MuJoCo: %s", one_line(message))


def quiet_mujoco() -> None:
    """Route MuJoCo's warnings through the ``cc_torchrl`` logger (the known-harmless ones dropped); once per
    process, and only where MuJoCo is already imported (nothing is imported for it).

    Examples:
        >>> quiet_mujoco()  # harmless without MuJoCo, and a second time
        >>> quiet_mujoco()
    """
    global _mujoco_quiet
    import sys

    mujoco = sys.modules.get("mujoco")
    if _mujoco_quiet or mujoco is None or not hasattr(mujoco, "set_mju_user_warning"):
        return
    mujoco.set_mju_user_warning(_mujoco_warning)
    _mujoco_quiet = True


def quiet_dependencies() -> None:
    """Filter, at their source, the dependency messages listed in this module's docstring.

    Examples:
        >>> quiet_dependencies()
        >>> [message for _, message in QUIET_WARNINGS]
        []
    """
    if "RL_LOGGING_LEVEL" not in os.environ:
        os.environ["RL_LOGGING_LEVEL"] = "WARNING"  # read by TorchRL when a worker process imports it
        logging.getLogger("torchrl").setLevel(logging.WARNING)
    for category, message in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
