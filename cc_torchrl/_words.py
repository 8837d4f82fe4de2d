"""Words for one-line messages: the standard library only, so that any layer may import it (the command line's
answers before torch is imported included).
"""

from __future__ import annotations

__all__ = ["one_line", "and_join"]


def one_line(text: object) -> str:
    """``text`` with every run of whitespace, newlines included, as one space.

    Examples:
        >>> one_line("Box(-2.0, 2.0,\\n    (1,), float32)")
        'Box(-2.0, 2.0, (1,), float32)'
        >>> one_line(ValueError("  no\\tsuch  file "))
        'no such file'
    """
    return " ".join(str(text).split())


def and_join(words: list[str]) -> str:
    """``words`` as a list in prose: commas, then "and" before the last.

    Examples:
        >>> and_join(["optim.lr", "optim.utd_ratio", "eval"]), and_join(["device"]), and_join([])
        ('optim.lr, optim.utd_ratio and eval', 'device', '')
    """
    return ", ".join(words[:-1]) + " and " + words[-1] if len(words) > 1 else "".join(words)
