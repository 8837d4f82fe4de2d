"""Typed config schemas, registered in Hydra's ConfigStore, and their validation.

In layers: ``cc_torchrl.configs.ranges`` (the range a field carries),
``cc_torchrl.configs.schema`` (the dataclasses users read; the loss group's come from
:mod:`cc_torchrl.algorithms`), ``cc_torchrl.configs.validation`` (ranges and the rules
that tie keys together), ``cc_torchrl.configs.devices`` (the ``device`` key) and
``cc_torchrl.configs.store`` (Hydra's ConfigStore).
"""

from cc_torchrl.configs.devices import resolve_device
from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.configs.ranges import Check, OneOf, Range, ranged
from cc_torchrl.configs.schema import *  # noqa: F403
from cc_torchrl.configs.schema import __all__ as _schema_all
from cc_torchrl.configs.store import register_configs
from cc_torchrl.configs.validation import check_with_env, validate

__all__ = [*_schema_all, "register_configs", "ConfigError", "Range", "OneOf", "Check", "ranged", "validate",
           "check_with_env", "resolve_device"]
