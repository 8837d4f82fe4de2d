"""cc_torchrl: off-policy continuous-control components on TorchRL.

The names below are imported on first use (:pep:`562`), so that ``cc-train --help`` and the
config schemas answer without importing torch.
"""

from cc_torchrl._lazy import lazy_exports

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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
