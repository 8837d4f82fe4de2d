"""The troubleshooting page's facts, taken from the code that warns.

``.. cc-health-check:: <name>``
    For one check of :data:`cc_torchrl.trainers.health.CHECKS`: its condition (from the module
    docstring of :mod:`cc_torchrl.trainers.health`), the ``health.*`` keys that tune it, and the
    warning ``cc-train`` prints, produced by a real :class:`~cc_torchrl.trainers.health.HealthMonitor`
    fed with numbers that trip the check.

``.. cc-nonfinite-error::``
    The message of :class:`~cc_torchrl.trainers.update.NonFiniteError`, made by the class itself.

``.. cc-exit-statuses::``
    The exit statuses of ``cc-train`` and ``cc-eval``, as a table, from
    :data:`cc_torchrl.exits.EXIT_STATUSES`: the table the code returns and ``--help`` prints.

A check without a ``cc-health-check`` section, or one that the example numbers below no longer
trip, is reported as a warning.
"""

from __future__ import annotations

import inspect
import logging
import re

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util import logging as sphinx_logging
from sphinx.util.docutils import SphinxDirective

from cc_torchrl.trainers import health

logger = sphinx_logging.getLogger(__name__)

#: Per check: the monitor's keyword arguments, the rewards it has seen, and windows of
#: diagnostics, the last of which trips the check (the first ones set its history).
EXAMPLES = {
    "q_overestimation": ({}, [1.0], [{"q_mean": 300.0, "q_max": 500.0, "q_min": -1.0}]),
    "twin_drift": ({}, [1.0], [{"q_mean": 100.0, "q_gap": 60.0}]),
    "entropy_collapse": ({"target_entropy": -1.0, "action_dim": 1}, [1.0],
                         [{"entropy": -9.0, "log_std_mean": -4.5}]),
    "alpha_pinned": ({"alpha_bounds": (0.01, None)}, [1.0], [{"alpha": 0.01}]),
    "td_growth": ({}, [1.0], [{"td_error_mean": 0.5}, {"td_error_mean": 20.0}]),
}

#: The ``health.*`` keys that tune each check.
KEYS = {
    "q_overestimation": ["health.q_margin"],
    "twin_drift": ["health.gap_ratio"],
    "entropy_collapse": ["health.entropy_margin", "loss.target_entropy"],
    "alpha_pinned": ["loss.min_alpha", "loss.max_alpha"],
    "td_growth": ["health.td_growth"],
}


def conditions() -> dict[str, str]:
    """``name -> condition`` from the definition list in the health module's docstring."""
    doc = inspect.getdoc(health) or ""
    out: dict[str, str] = {}
    current = None
    for line in doc.splitlines():
        match = re.match(r"^``(\w+)``\s*$", line)
        if match:
            current = match.group(1)
            out[current] = ""
        elif current and line.startswith("    "):
            out[current] = (out[current] + " " + line.strip()).strip()
        elif line.strip():
            current = None
    return out


class _Capture(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def example_warning(name: str) -> str | None:
    """The warning a monitor prints for ``name`` on the example numbers, or ``None``."""
    kwargs, rewards, windows = EXAMPLES[name]
    capture = _Capture()
    log = logging.Logger(f"docs.health.{name}")
    log.addHandler(capture)
    monitor = health.HealthMonitor(gamma=0.99, logger=log, **kwargs)
    import torch

    monitor.observe_rewards(torch.tensor(rewards))
    flags = {}
    for frame, window in enumerate(windows, start=1):
        flags = monitor.check(window, frame=1000 * frame)
    if flags.get(f"health/{name}") != 1.0:
        return None
    return next((m for m in capture.messages if f"health: {name} " in m), None)


def _documented(env) -> set[str]:
    if not hasattr(env, "cc_health_checks"):
        env.cc_health_checks = set()
    return env.cc_health_checks


class HealthCheck(SphinxDirective):
    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        name = self.arguments[0]
        if name not in health.CHECKS:
            raise self.error(f"{name!r} is not in cc_torchrl.trainers.health.CHECKS {health.CHECKS}")
        _documented(self.env).add(name)
        condition = conditions().get(name)
        if condition is None:
            logger.warning("health reference: the docstring of cc_torchrl.trainers.health does not define %r",
                           name, type="cc_health", subtype="undocumented", location=self.get_location())
        lines = [f"**Check** ``{name}``: {condition or ''}", ""]
        if KEYS.get(name):
            lines += ["Tuned by " + ", ".join(f"``{k}``" for k in KEYS[name])
                      + " (see :ref:`the configuration reference <config-health>`).", ""]
        message = example_warning(name) if name in EXAMPLES else None
        if message is None:
            logger.warning("health reference: the example numbers for %r no longer trip the check; update "
                           "EXAMPLES in docs/_ext/health_reference.py", name, type="cc_health", subtype="example",
                           location=self.get_location())
        else:
            lines += ["What ``cc-train`` prints (made by :class:`~cc_torchrl.trainers.health.HealthMonitor` "
                      "from example numbers when these docs were built):", "", "::", ""]
            lines += [f"    {line}" for line in _wrap(message)] + [""]
        container = nodes.Element()
        self.state.nested_parse(StringList(lines, source=f"<cc-health-check {name}>"), self.content_offset, container)
        return container.children


class NonFiniteMessage(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        from cc_torchrl.trainers.update import NonFiniteError

        error = NonFiniteError("loss_qvalue", "loss", float("nan"), 4321)
        error.frame, error.checkpoint = 5400, "outputs/<date>/<time>/checkpoints/frames_000000005000"
        lines = ["::", "", *(f"    {line}" for line in _wrap(f"NonFiniteError: {error}")), ""]
        container = nodes.Element()
        self.state.nested_parse(StringList(lines, source="<cc-nonfinite-error>"), self.content_offset, container)
        return container.children


def _wrap(text: str, width: int = 92) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width=width, break_long_words=False, break_on_hyphens=False)


def _merge(app, env, docnames, other) -> None:
    _documented(env).update(_documented(other))


def _check_all(app: Sphinx, env) -> None:
    for name in health.CHECKS:
        if name not in _documented(env):
            logger.warning("health reference: check %r has no '.. cc-health-check:: %s' section", name, name,
                           type="cc_health", subtype="undocumented")


class ExitStatuses(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        from cc_torchrl.exits import EXIT_STATUSES

        lines = [".. list-table::", "   :header-rows: 1", "   :widths: 1 5", "", "   * - status", "     - meaning"]
        for status, meaning in EXIT_STATUSES.items():
            lines += [f"   * - ``{status}``", f"     - {meaning[0].upper()}{meaning[1:]}."]
        container = nodes.Element()
        self.state.nested_parse(StringList(lines, source="<cc-exit-statuses>"), self.content_offset, container)
        return container.children


def setup(app: Sphinx) -> dict:
    app.add_directive("cc-health-check", HealthCheck)
    app.add_directive("cc-nonfinite-error", NonFiniteMessage)
    app.add_directive("cc-exit-statuses", ExitStatuses)
    app.connect("env-merge-info", _merge)
    app.connect("env-check-consistency", _check_all)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
