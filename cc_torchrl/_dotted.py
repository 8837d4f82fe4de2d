"""Nested mappings as ``{dotted key: leaf}``: what ``cc-report`` groups runs by and what a resumed run compares.

The standard library only, so that ``cc-report`` answers at once and the pipeline may import it from any layer.
"""

from __future__ import annotations

__all__ = ["flatten"]


def flatten(node, prefix: str = "") -> dict:
    """``{dotted key: leaf}`` of a nested dict; lists and every other value are leaves, an empty dict has none.

    Examples:
        >>> flatten({"loss": {"name": "td3", "gamma": 0.99}, "seed": 0, "env": {}, "eval": {"every": [1, 2]}})
        {'loss.name': 'td3', 'loss.gamma': 0.99, 'seed': 0, 'eval.every': [1, 2]}
        >>> flatten(3)
        {'': 3}
    """
    if isinstance(node, dict):
        out = {}
        for key, value in node.items():
            out.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: node}
