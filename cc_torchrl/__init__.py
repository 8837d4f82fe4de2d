"""cc_torchrl: off-policy continuous-control components on TorchRL.

The names below are imported on first use (:pep:`562`), so that ``cc-train --help`` and the
config schemas answer without importing torch.
"""

import importlib

__version__ = "0.1.0"

#: name -> the module it comes from
_EXPORTS = {
    "DDPGLoss": "cc_torchrl.objectives",
    "TD3Loss": "cc_torchrl.objectives",
    "SACLoss": "cc_torchrl.objectives",
    "SD3Loss": "cc_torchrl.objectives",
    "load_agent": "cc_torchrl.agent",
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'cc_torchrl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
