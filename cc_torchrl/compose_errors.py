"""Hydra's and OmegaConf's errors while composing a config, as the one line ``cc-train`` prints: the key, the
value and what was expected.

Read from the exceptions' own fields (the missing option and the group's options, the override, the key and its
schema); from their text only where Hydra and OmegaConf keep nothing else (the type a value was expected to have,
an enum's options). Hydra and OmegaConf only: no torch.
"""

from __future__ import annotations

import dataclasses
import difflib
import re

from cc_torchrl._words import one_line

__all__ = ["compose_error"]

#: the type names in OmegaConf's conversion messages, as the line says what was expected
_TYPES = {"Float": "a number", "Integer": "an integer", "Boolean": "true or false", "bool": "true or false",
          "String": "a string", "str": "a string"}


def _no_links(text: str) -> str:
    return re.sub(r"\s*See https?://\S+( for details)?\.?", "", text)


def _did_you_mean(word: str, options, prefix: str = "") -> str:
    close = difflib.get_close_matches(str(word), [str(o) for o in options], n=1)
    return f" (did you mean {prefix}{close[0]}?)" if close else ""


def compose_error(err: BaseException) -> str | None:
    """One line for an error Hydra or OmegaConf found while composing: the key, the value, what was
    expected; ``None`` for any other error.

    Examples:
        >>> from hydra.errors import MissingConfigException
        >>> compose_error(MissingConfigException("...", "env/pendulm", ["hopper", "pendulum"]))
        "env='pendulm' is not an option of env; expected one of hopper, pendulum (did you mean pendulum?)."
        >>> compose_error(ValueError("not Hydra's")) is None
        True
    """
    from hydra.errors import (ConfigCompositionException, HydraException, MissingConfigException,
                              OverrideParseException)
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

    cause = err.__cause__ if isinstance(err.__cause__, OmegaConfBaseException) else err
    if isinstance(err, MissingConfigException) and err.missing_cfg_file and err.options is not None:
        group, _, option = err.missing_cfg_file.rpartition("/")
        options = sorted(err.options)
        return (f"{group}={option!r} is not an option of {group}; expected one of {', '.join(options)}"
                f"{_did_you_mean(option, options)}.")
    if isinstance(err, OverrideParseException):
        reason = one_line(_no_links(err.message))
        return (f"the override {err.override!r} cannot be parsed ({reason}); expected key=value, group=option, "
                "+key=value or ~key (a value with spaces or brackets in quotes).")
    if isinstance(cause, ValidationError):
        first = _no_links(str(cause.msg)).splitlines()[0].strip()
        kind = re.search(r"converted to (\w+)|not a valid (\w+)", first)
        expected = _TYPES.get(next(g for g in kind.groups() if g), None) if kind else None
        if expected is None:
            options = re.search(r"expected one of \[(.*)\]", first)
            expected = f"one of {options.group(1)}" if options else "a value of the key's type"
        return f"{cause.full_key}={cause.value!r} is not supported; expected {expected} ({first})."
    if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and cause.full_key:
        parent, _, key = str(cause.full_key).rpartition(".")
        schema = cause.object_type
        if dataclasses.is_dataclass(schema):
            keys = [f.name for f in dataclasses.fields(schema)]
            where = f"{parent} ({schema.__name__})" if parent else "the config"
            return (f"{cause.full_key} is not a key of {where}; expected one of {', '.join(keys)}"
                    f"{_did_you_mean(key, keys, f'{parent}.' if parent else '')}.")
        return f"{cause.full_key} is not a key of {parent or 'the config'}; expected an existing key."
    if isinstance(err, (ConfigCompositionException, HydraException, OmegaConfBaseException)):
        text = one_line(_no_links(str(err)))
        if cause is not err:
            text += f" ({one_line(_no_links(str(cause.msg if hasattr(cause, 'msg') else cause)))})"
        return text
    return None
