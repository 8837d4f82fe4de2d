"""The ``device`` key: which devices exist on this machine, and what ``auto`` picks."""

from __future__ import annotations

from typing import Any

from cc_torchrl.configs.errors import ConfigError

__all__ = ["resolve_device"]


def device_problem(name: Any) -> str | None:
    """Why ``name`` is not a usable device on this machine, or ``None`` when it is."""
    import torch

    if name == "auto":
        return None
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        return "not a device name"
    if device.type == "cpu":
        return None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            return "no CUDA device on this machine"
        if device.index is not None and device.index >= count:
            return f"this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
        return None
    if device.type == "mps":
        return None if torch.backends.mps.is_available() else "no MPS device on this machine"
    return f"cc_torchrl runs on cpu or cuda, not {device.type}"


def resolve_device(name: str):
    """The ``torch.device`` for ``device=name``: ``auto`` picks CUDA when available, else the CPU.

    Raises:
        ConfigError: the device does not exist on this machine.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
        >>> resolve_device("tpu")
        Traceback (most recent call last):
        ...
        cc_torchrl.configs.errors.ConfigError: device='tpu' is not supported (not a device name); expected ...
    """
    import torch

    problem = device_problem(name)
    if problem is not None:
        raise ConfigError(f"device={name!r} is not supported ({problem}); expected auto, cpu or an existing device.")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
