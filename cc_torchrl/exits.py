"""The exit statuses of ``cc-train`` and ``cc-eval``, defined once: the code returns them, ``cc-train --help``
lists them (its header's ``${cc.exit_statuses:}``) and the docs render the same table.

The standard library only, so that the command lines answer at once.

Examples:
    >>> EXIT_STATUSES[EXIT_NON_FINITE]
    'a NaN or Inf loss, gradient, observation or reward stopped the run'
    >>> print(exit_statuses_text(width=60))  # doctest: +ELLIPSIS
    Exit status: 0 the run is done, or SIGTERM stopped it after a
    final checkpoint; 2 a bad config, environment or output
    ...
"""

from __future__ import annotations

import textwrap

__all__ = ["EXIT_DONE", "EXIT_USER_ERROR", "EXIT_NON_FINITE", "EXIT_ENV_CRASH", "EXIT_OUTPUT", "EXIT_SIGINT",
           "EXIT_FORCED", "EXIT_STATUSES", "exit_statuses_text"]

#: an exit status by name; :data:`EXIT_STATUSES` says what each means
EXIT_DONE, EXIT_USER_ERROR, EXIT_NON_FINITE, EXIT_ENV_CRASH, EXIT_OUTPUT, EXIT_SIGINT = 0, 2, 3, 4, 5, 130
#: a second signal: 128 + the signal's number (143 for SIGTERM, 130 for SIGINT)
EXIT_FORCED = "128 + signal"

#: status -> what it means
EXIT_STATUSES: dict[int | str, str] = {
    EXIT_DONE: "the run is done, or SIGTERM stopped it after a final checkpoint",
    EXIT_USER_ERROR: "a bad config, environment or output directory, in one line, before anything is written",
    EXIT_NON_FINITE: "a NaN or Inf loss, gradient, observation or reward stopped the run",
    EXIT_ENV_CRASH: "the environment raised or a collector worker died, after a checkpoint of the progress",
    EXIT_OUTPUT: "the run directory could not be written mid-run (a full disk)",
    EXIT_SIGINT: "SIGINT (Ctrl-C), after a final checkpoint",
    EXIT_FORCED: "a second signal during the stop: at once, without waiting",
}


def exit_statuses_text(width: int = 100) -> str:
    """The statuses as one paragraph, for ``cc-train --help``."""
    text = "Exit status: " + "; ".join(f"{code} {meaning}" for code, meaning in EXIT_STATUSES.items()) + "."
    return textwrap.fill(text, width=width)
