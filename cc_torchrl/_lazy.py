"""Packages whose names are imported on first use (:pep:`562`), so that importing the package is cheap."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable


def lazy_exports(package: str, exports: dict[str, str]) -> tuple[Callable, Callable]:
    """The ``__getattr__`` and ``__dir__`` of ``package``, which imports each name of ``exports``
    (``name -> module``) from its module when it is first read, and keeps it.

    Examples:
        >>> getattr_, dir_ = lazy_exports("cc_torchrl", {"SACLoss": "cc_torchrl.objectives"})
        >>> getattr_("SACLoss").__name__, "SACLoss" in dir_()
        ('SACLoss', True)
    """
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(exports[name]), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *exports})

    return __getattr__, __dir__
