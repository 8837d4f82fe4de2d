"""Typed config schemas, registered in Hydra's ConfigStore."""

from cc_torchrl.configs.schema import *  # noqa: F403
from cc_torchrl.configs.schema import __all__ as _schema_all
from cc_torchrl.configs.store import register_configs

__all__ = [*_schema_all, "register_configs"]
