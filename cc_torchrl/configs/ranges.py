"""The range every config key carries: ``ranged(default, check)`` fields, read back by validation."""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

__all__ = ["Range", "OneOf", "Check", "ranged", "imported"]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Range:
    """A numeric range; every value must be finite (``nan`` and ``inf`` are out of every range).

    Args:
        low: smallest allowed value; ``None`` for no lower bound.
        high: largest allowed value; ``None`` for no upper bound.
        low_open: exclude ``low`` itself.
        high_open: exclude ``high`` itself.
        integer: only integers.
        optional: also accept ``null`` (``None``).

    Examples:
        >>> Range(0, 1, high_open=True)(0.99), Range(0, 1, high_open=True)(1.0)
        (True, False)
        >>> Range(0, 1, high_open=True).describe()
        'a number in [0, 1)'
        >>> Range(1, integer=True, optional=True).describe()
        'null or an integer >= 1'
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    optional: bool = False

    def __call__(self, value: Any) -> bool:
        if value is None:
            return self.optional
        if not _is_number(value) or not math.isfinite(value) or (self.integer and not isinstance(value, int)):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (self.high is not None and (value >= self.high if self.high_open else value > self.high))

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        if self.low is not None and self.high is not None:
            text = f"{kind} in {'(' if self.low_open else '['}{self.low}, {self.high}{')' if self.high_open else ']'}"
        elif self.low is not None:
            text = f"{kind} {'>' if self.low_open else '>='} {self.low}"
        elif self.high is not None:
            text = f"{kind} {'<' if self.high_open else '<='} {self.high}"
        else:
            text = f"a finite {kind.split()[-1]}"
        return f"null or {text}" if self.optional else text


@dataclass(frozen=True)
class OneOf:
    """One of a fixed set of values.

    Args:
        options: the allowed values, or a function returning them (a registry that grows).

    Examples:
        >>> OneOf(("l2", "l1"))("l1"), OneOf(("l2", "l1")).describe()
        (True, "one of 'l2', 'l1'")
    """

    options: tuple | Callable[[], tuple]

    def _options(self) -> tuple:
        return tuple(self.options()) if callable(self.options) else self.options

    def __call__(self, value: Any) -> bool:
        return value in self._options()

    def describe(self) -> str:
        return "one of " + ", ".join(repr(o) for o in self._options())


def imported(path: str) -> Callable[[], tuple]:
    """``"module:NAME"`` as a function returning ``tuple(NAME)``, imported on its first call: a schema
    names the library's own list of options without importing the library (and torch) when the schema is
    defined, so that ``cc-train --help`` and compose-time errors answer at once.

    Examples:
        >>> OneOf(imported("cc_torchrl.envs:VECTORIZATION")).describe()
        "one of 'sync', 'async', 'serial', 'parallel'"
    """
    module, name = path.split(":")

    def options() -> tuple:
        return tuple(getattr(importlib.import_module(module), name))

    return options


@dataclass(frozen=True)
class Check:
    """Any predicate with the text that says what it expects.

    Args:
        predicate: ``value -> bool``; a ``TypeError`` or ``ValueError`` it raises counts as ``False``.
        text: what an accepted value is, for the error message ("expected <text>").

    Examples:
        >>> positive_sizes = Check(lambda v: len(v) > 0 and all(n >= 1 for n in v), "a non-empty list of integers >= 1")
        >>> positive_sizes([256, 256]), positive_sizes([256, 0])
        (True, False)
    """

    predicate: Callable[[Any], bool]
    text: str

    def __call__(self, value: Any) -> bool:
        try:
            return bool(self.predicate(value))
        except (TypeError, ValueError):
            return False

    def describe(self) -> str:
        return self.text


def ranged(default: Any = MISSING, check: Range | OneOf | Check | None = None, *, factory: Callable | None = None):
    """A dataclass field with its range, read back by :func:`validate`.

    Args:
        default: the field's default.
        check: the range (:class:`Range`, :class:`OneOf` or :class:`Check`).

    Keyword Args:
        factory: a default factory instead of ``default`` (lists).

    Examples:
        >>> import dataclasses
        >>> @dataclass
        ... class Example:
        ...     tau: float = ranged(0.005, Range(0, 1, low_open=True))
        >>> dataclasses.fields(Example)[0].metadata["check"].describe()
        'a number in (0, 1]'
    """
    metadata = {"check": check}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


POSITIVE = Range(0, low_open=True)
NON_NEGATIVE = Range(0)
COUNT = Range(1, integer=True)  # an integer >= 1
FRACTION = Range(0, 1)  # [0, 1]
#: the largest seed: the evaluation environment's (seed + 10,000) and the collector's (seed + frames)
#: must stay within what every generator takes (numpy's legacy seeds are below 2**32)
MAX_SEED = 2**31 - 1
ENTROPY = Check(lambda v: v == "auto" or (_is_number(v) and math.isfinite(v)), "'auto' or a finite number")
