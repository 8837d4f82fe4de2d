"""The one error a configuration raises."""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A configuration the pipeline cannot run; the message names the key, the value and what was expected."""
