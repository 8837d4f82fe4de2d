"""The one error a configuration raises, defined here once: below every module that raises it (the ranges, the
device check, validation, the resume checks, the pipeline) and importing nothing. The package imports it from
here; its public name is :class:`cc_torchrl.configs.ConfigError`."""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A configuration the pipeline cannot run; the message names the key, the value and what was expected."""
