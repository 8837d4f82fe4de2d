"""``cc-report``: runs side by side (also ``python -m cc_torchrl.report``).

Examples::

    cc-train -m loss=td3,sac seed=0,1 collector.total_frames=3000 env=pendulum
    cc-report multirun/<date>/<time>             # writes report.md and report.png in it
    cc-report outputs/a outputs/b --table cmp.md --plot cmp.png
    cc-report multirun/ --force                  # every sweep under multirun/, any environment

A *run* is a directory that ``cc-train`` wrote: ``summary.json``, ``.hydra/config.yaml`` (the
resolved config) and, with the CSV logger, ``logs/scalars/eval/return_mean.csv`` (the
evaluation curve). Every path given is a run, or a directory searched for runs below it (a
Hydra multirun directory ``multirun/<date>/<time>``, whose numbered subdirectories are runs,
or any folder above such directories).

Runs are grouped by the config keys whose values differ between them, except ``seed`` (runs
that differ only in it are replicates of one group) and ``resume`` (how a run was started, not
what it trains). A key that follows from a differing option's name -- ``loss.policy_delay``
when ``loss.name`` differs and every run of one loss has the same delay -- groups the runs
like that option and is left out of the table and the legend.

Per group the report gives the final and the best evaluation return (each run's own, from
its ``summary.json``) as the mean over seeds with a 95% bootstrap confidence interval of that
mean (``scipy.stats.bootstrap``, percentile method, 9999 resamples, a fixed random seed so
that a report is reproducible), the interquartile mean of the final returns
(``scipy.stats.trim_mean`` with 25% cut at each end) from 3 seeds on, the frames and the
frames per second (mean over seeds). With one seed there is no interval, and the table says so
("—"); with two the interval only spans the two values, which understates the uncertainty.

A run with nothing to report yet is skipped, with one line on stderr naming it and why, and the
report says how many were skipped: a run without ``summary.json`` (unfinished: still running,
stopped or killed; or failed, with the exit status its sweep recorded) and a run without
evaluations (``eval.episodes=0``). ``--strict`` refuses them instead. With ``--unfinished``, a run
without ``summary.json`` whose sweep recorded no failure (stopped or killed, or still running) is
reported from its CSV evaluation log instead, to its last evaluation, and marked as unfinished
("(unfinished)" beside its seed).

Exit status: 0 when the report is written; 2 for bad input (no runs found, nothing left once the
unfinished runs are skipped, runs of different environments without ``--force``, a corrupt
``summary.json`` or config; with ``--strict``, a run without evaluations or without
``summary.json``), reported as one line on stderr naming the path, the field and what was
expected.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cc_torchrl._dotted import flatten
from cc_torchrl._words import one_line

__all__ = ["ReportError", "UnfinishedRun", "ReportedRun", "Group", "find_runs", "load_run", "group_runs",
           "markdown_report", "draw_groups", "plot_groups", "main"]

#: confidence level of the bootstrap intervals
CONFIDENCE = 0.95
#: bootstrap resamples per interval
RESAMPLES = 9999
#: seed of the bootstrap's random generator (the same runs always give the same report)
BOOTSTRAP_SEED = 0
#: config keys that never define a group: the seed (replicates) and how a run was started
IGNORED_KEYS = frozenset({"seed", "resume"})
#: the evaluation curve that the CSV logger writes, relative to a run directory
CURVE_CSV = Path("logs") / "scalars" / "eval" / "return_mean.csv"
#: the training frames per second, logged every ``logger.every`` frames (an unfinished run's last one is reported)
FPS_CSV = Path("logs") / "scalars" / "train" / "fps.csv"

NO_VALUE = "—"  # shown where a number is undefined (one seed's interval, fewer than 3 seeds' IQM)
_ABSENT = object()  # a key that a run's config does not have (e.g. loss.policy_noise of SAC)


class ReportError(Exception):
    """Bad input: ``cc-report`` prints it as one line and exits with status 2."""


class UnfinishedRun(ReportError):
    """A run with nothing to report yet (no ``summary.json``, or no evaluation): ``cc-report``
    skips it, naming ``path`` and ``reason``, unless ``--strict`` makes it an error."""

    def __init__(self, path: Path, reason: str, message: str) -> None:
        super().__init__(message)
        self.path, self.reason = path, reason


@dataclass(frozen=True)
class ReportedRun:
    """One finished ``cc-train`` run, as read from its directory by :func:`load_run`.

    Attributes:
        path: the run directory.
        config: the resolved config, flattened to dotted keys (``{"loss.name": "td3", ...}``).
        summary: ``summary.json`` as written by the training loop.
        curve: ``(frames, evaluation return)`` pairs, from the CSV log; the final point alone
            when the run logged no CSV (``logger`` other than ``csv``).
        finished: ``False`` for a run without ``summary.json`` reported from its logs (``--unfinished``):
            its ``summary`` is made from them, to its last evaluation.
    """

    path: Path
    config: dict
    summary: dict
    curve: tuple[tuple[int, float], ...]
    finished: bool = True

    @property
    def seed(self) -> int:
        """The run's ``seed``."""
        return self.summary["seed"]

    @property
    def env(self) -> str:
        """The run's environment id (``env.name``)."""
        return self.summary["env"]


@dataclass
class Group:
    """Runs with the same config but for the seed.

    Attributes:
        values: the group's value of each key shown (:func:`group_runs`' first result).
        runs: its runs, in the order they were found.
    """

    values: dict
    runs: list[ReportedRun] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        """The seeds of the group's runs, in their order."""
        return [run.seed for run in self.runs]

    def label(self) -> str:
        """``key=value`` for every key shown, or ``"all runs"`` when nothing differs."""
        return ", ".join(f"{k}={_text(v)}" for k, v in self.values.items()) or "all runs"


# -- reading runs ----------------------------------------------------------------------------


def _shown(path: Path) -> str:
    """``path`` relative to the working directory where that is shorter."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return rel if len(rel) < len(str(path)) else str(path)


def _is_run(path: Path) -> bool:
    return (path / "summary.json").is_file() or (path / ".hydra" / "config.yaml").is_file()


def _natural(path: Path):
    return (0, int(path.name), "") if path.name.isdigit() else (1, 0, path.name)


def find_runs(paths: Iterable[str | Path]) -> list[Path]:
    """The run directories that ``paths`` name or hold, each once, in a natural order.

    A path that is a run is taken as it is; any other directory is searched below (without
    entering runs or hidden folders), numbered subdirectories in numeric order.

    Raises:
        ReportError: a path that is not a directory, or no run anywhere.
    """
    found: list[Path] = []
    seen: set[Path] = set()

    def walk(path: Path) -> None:
        key = path.resolve()
        if key in seen:  # given twice, or reached again through a link
            return
        seen.add(key)
        if _is_run(path):
            found.append(path)
            return
        try:
            children = [c for c in path.iterdir() if c.is_dir() and not c.name.startswith(".")]
        except OSError:  # a folder that cannot be listed holds no run that could be read
            return
        for child in sorted(children, key=_natural):
            walk(child)

    paths = [Path(p) for p in paths]
    for path in paths:
        if not path.is_dir():
            raise ReportError(f"{_shown(path)}: no such directory; expected a run directory (with summary.json and "
                              ".hydra/config.yaml) or a multirun directory holding runs.")
        walk(path)
    if not found:
        where = ", ".join(_shown(p) for p in paths) or "(no path given)"
        raise ReportError(f"no runs found in {where}; expected run directories with summary.json and "
                          ".hydra/config.yaml, as cc-train writes them (a multirun directory multirun/<date>/<time>).")
    return found


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


#: the summary fields cc-report reads: name -> (accepts, what is expected)
_SUMMARY_FIELDS = {
    "frames": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0"),
    "seed": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "env": (lambda v: isinstance(v, str) and v != "", "an environment id"),
    "eval_return_mean": (lambda v: v is None or _number(v), "a number or null"),
    "best_eval_return": (lambda v: v is None or _number(v), "a number or null"),
    "fps": (lambda v: v is None or _number(v), "a number or null"),
}


def _sweep_exit(run_dir: Path) -> int | None:
    """The exit status that a sweep recorded for the job of ``run_dir`` (``None``: no record)."""
    job = run_dir.parent / ".jobs" / f"{run_dir.name}.json"  # cc-train's record of a sweep's job
    try:
        code = json.loads(job.read_text()).get("code")
    except (OSError, ValueError, AttributeError):
        return None
    return code if isinstance(code, int) else None


def _why_unfinished(run_dir: Path) -> str:
    """Why a run has no ``summary.json``: the exit status its sweep recorded, if it failed."""
    code = _sweep_exit(run_dir)
    if code:
        return f"failed with exit {code}"
    return "unfinished (no summary.json: still running, stopped or killed; resume=true finishes it)"


def _read_summary(path: Path) -> dict:
    where = _shown(path)
    expected = "expected the summary.json that cc-train writes at the end of a run"
    if not path.is_file():
        reason = _why_unfinished(path.parent)
        why = "the run " + reason if reason.startswith("failed") else "the run did not finish?"
        raise UnfinishedRun(path.parent, reason, f"{where}: missing ({why}); {expected}.")
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise ReportError(f"{where}: unreadable ({err}); {expected}.") from err
    except json.JSONDecodeError as err:
        raise ReportError(f"{where}: not valid JSON ({err}); {expected}.") from err
    if not isinstance(summary, dict):
        raise ReportError(f"{where}: holds a {type(summary).__name__}, not an object; {expected}.")
    for name, (accepts, what) in _SUMMARY_FIELDS.items():
        if name not in summary:
            raise ReportError(f"{where}: no field {name!r}; {expected}.")
        if not accepts(summary[name]):
            raise ReportError(f"{where}: {name}={summary[name]!r}; expected {what}.")
    return summary


def _read_config(path: Path) -> dict:
    import yaml

    where = _shown(path)
    expected = "expected the resolved config that Hydra saves with every run"
    if not path.is_file():
        raise ReportError(f"{where}: missing; {expected}.")
    try:
        config = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ReportError(f"{where}: unreadable ({one_line(err)}); {expected}.") from err
    if not isinstance(config, dict):
        raise ReportError(f"{where}: holds a {type(config).__name__}, not a mapping; {expected}.")
    return flatten(config)


def _read_curve(path: Path) -> list[tuple[int, float]]:
    """``step,value`` rows of a TorchRL CSV log; the last value of a step repeated wins."""
    points: dict[int, float] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            step, value = line.split(",")
            points[int(float(step))] = float(value)
        except ValueError as err:
            raise ReportError(f"{_shown(path)}: line {number} is {line!r}; expected 'frames,return' as the CSV "
                              "logger writes it.") from err
    return sorted(points.items())


def _summary_from_logs(path: Path, config: dict, curve: list[tuple[int, float]], reason: str) -> dict:
    """The summary fields cc-report reads, for an unfinished run: its last evaluation, its best one, and its
    last logged frames per second."""
    if not curve:
        raise UnfinishedRun(path, f"{reason}; no evaluation in its logs ({CURVE_CSV.as_posix()}) to report from",
                            f"{_shown(path / 'summary.json')}: missing (the run did not finish?), and no evaluation "
                            f"in {CURVE_CSV.as_posix()}; expected a finished run or one that logged evaluations "
                            "with logger=csv.")
    for key, accepts, what in (("seed", _SUMMARY_FIELDS["seed"][0], "an integer"),
                               ("env.name", _SUMMARY_FIELDS["env"][0], "an environment id")):
        if not accepts(config.get(key)):
            raise ReportError(f"{_shown(path / '.hydra' / 'config.yaml')}: {key}={config.get(key)!r}; expected "
                              f"{what}, as in the resolved config that Hydra saves with every run.")
    fps = _read_curve(path / FPS_CSV) if (path / FPS_CSV).is_file() else []
    return {"frames": curve[-1][0], "seed": config["seed"], "env": config["env.name"],
            "eval_return_mean": curve[-1][1], "best_eval_return": max(r for _, r in curve),
            "fps": fps[-1][1] if fps else None}


def load_run(path: str | Path, unfinished: bool = False) -> ReportedRun:
    """Read one run directory: its summary, its resolved config, its evaluation curve.

    Args:
        path: the run directory.
        unfinished: report a run without ``summary.json`` whose sweep recorded no failure from its CSV
            evaluation log, to its last evaluation (``ReportedRun.finished`` is then ``False``).

    Raises:
        UnfinishedRun: no ``summary.json`` (the run is unfinished or failed; with ``unfinished``, a failed
            one, or one with no evaluation logged), or no evaluation (``eval.episodes=0``).
        ReportError: a corrupt ``summary.json``, a missing or corrupt ``.hydra/config.yaml``.
    """
    path = Path(path)
    from_logs = unfinished and not (path / "summary.json").is_file() and not _sweep_exit(path)
    summary = None if from_logs else _read_summary(path / "summary.json")
    config = _read_config(path / ".hydra" / "config.yaml")
    csv = path / CURVE_CSV
    curve = [(f, r) for f, r in _read_curve(csv) if math.isfinite(r)] if csv.is_file() else []
    if from_logs:
        summary = _summary_from_logs(path, config, curve, _why_unfinished(path))
        return ReportedRun(path, config, summary, tuple(curve), finished=False)
    final = summary["eval_return_mean"]
    if final is None or not math.isfinite(final):
        episodes = config.get("eval.episodes", "?")
        raise UnfinishedRun(path, f"no evaluation (eval.episodes={episodes})",
                            f"{_shown(path)}: no evaluation return in summary.json (eval_return_mean=null, "
                            f"eval.episodes={episodes}); expected a run that evaluated its policy (eval.episodes > 0).")
    if summary["best_eval_return"] is None:
        summary = {**summary, "best_eval_return": max([final, *(r for _, r in curve)])}
    if not curve:
        curve = [(summary["frames"], final)]
    return ReportedRun(path, config, summary, tuple(curve))


# -- grouping --------------------------------------------------------------------------------


def _canon(value) -> str:
    return "\x00absent" if value is _ABSENT else json.dumps(value, sort_keys=True)


def _relevant(run: ReportedRun) -> dict:
    return {k: v for k, v in run.config.items() if k not in IGNORED_KEYS and not k.startswith("hydra.")}


def group_runs(runs: Sequence[ReportedRun]) -> tuple[list[str], list[Group]]:
    """Group ``runs`` by every config key but the seed; name the keys that tell groups apart.

    Returns:
        The keys shown (those whose values differ between runs, less the ones that follow from
        a differing ``<group>.name``) and the groups, in the order of their first run.

    Example:
        >>> from pathlib import Path
        >>> def run(seed, **config):
        ...     return ReportedRun(Path(f"r{seed}"), {"seed": seed, **config}, {"seed": seed}, ())
        >>> keys, groups = group_runs([
        ...     run(0, **{"loss.name": "td3", "loss.policy_delay": 2, "optim.lr": 3e-4}),
        ...     run(1, **{"loss.name": "td3", "loss.policy_delay": 2, "optim.lr": 3e-4}),
        ...     run(2, **{"loss.name": "sac", "loss.policy_delay": 1, "optim.lr": 3e-4}),
        ... ])
        >>> keys                                     # loss.policy_delay follows from loss.name
        ['loss.name']
        >>> [(g.label(), g.seeds) for g in groups]
        [('loss.name=td3', [0, 1]), ('loss.name=sac', [2])]
    """
    configs = [_relevant(run) for run in runs]
    keys: list[str] = []
    for config in configs:
        keys += [k for k in config if k not in keys]
    differing = [k for k in keys if len({_canon(c.get(k, _ABSENT)) for c in configs}) > 1]

    def implied(key: str) -> bool:
        """``key``'s value is a function of its section's differing ``name``."""
        name = key.split(".", 1)[0] + ".name"
        if key == name or name not in differing:
            return False
        by_name: dict[str, str] = {}
        for config in configs:
            value = _canon(config.get(key, _ABSENT))
            if by_name.setdefault(_canon(config.get(name, _ABSENT)), value) != value:
                return False
        return True

    shown = [k for k in differing if not implied(k)]
    groups: dict[tuple, Group] = {}
    for run, config in zip(runs, configs, strict=True):
        # the shown keys tell the same groups apart as all differing keys: an implied key
        # follows from a name key, which is always shown
        ident = tuple(_canon(config.get(k, _ABSENT)) for k in shown)
        group = groups.setdefault(ident, Group({k: config.get(k, _ABSENT) for k in shown}))
        group.runs.append(run)
    return shown, list(groups.values())


# -- statistics ------------------------------------------------------------------------------


def _mean_ci(values: Sequence[float]) -> tuple[float, tuple[float, float] | None]:
    """The mean and its bootstrap interval (None from fewer than two values)."""
    import numpy as np
    from scipy.stats import bootstrap

    data = np.asarray(values, dtype=float)
    mean = float(data.mean())
    if len(data) < 2:
        return mean, None
    if np.all(data == data[0]):  # every resample has the same mean
        return mean, (mean, mean)
    result = bootstrap((data,), np.mean, confidence_level=CONFIDENCE, n_resamples=RESAMPLES, method="percentile",
                       rng=np.random.default_rng(BOOTSTRAP_SEED))
    ci = result.confidence_interval
    return mean, (float(ci.low), float(ci.high))


def _iqm(values: Sequence[float]) -> float | None:
    from scipy.stats import trim_mean

    return float(trim_mean(values, 0.25)) if len(values) >= 3 else None


def _group_curve(group: Group) -> list[tuple[int, float, float | None, float | None]]:
    """``(frames, mean, low, high)`` over the seeds that evaluated at each frame."""
    frames = sorted({f for run in group.runs for f, _ in run.curve})
    per_run = [dict(run.curve) for run in group.runs]
    out = []
    for f in frames:
        mean, ci = _mean_ci([c[f] for c in per_run if f in c])
        out.append((f, mean, *(ci if ci is not None else (None, None))))
    return out


# -- output ----------------------------------------------------------------------------------


def _text(value) -> str:
    if value is _ABSENT:
        return NO_VALUE
    if value is None:
        return "null"
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _num(value: float | None, digits: int = 1) -> str:
    return NO_VALUE if value is None else f"{value:.{digits}f}"


def _interval(ci: tuple[float, float] | None) -> str:
    return NO_VALUE if ci is None else f"[{ci[0]:.1f}, {ci[1]:.1f}]"


def _range(values: Sequence[float], digits: int = 0) -> str:
    low, high = min(values), max(values)
    return f"{low:.{digits}f}" if low == high else f"{low:.{digits}f}–{high:.{digits}f}"


def _table(keys: Sequence[str], groups: Sequence[Group]) -> list[str]:
    header = [*keys, "seeds", "final return", f"final {CONFIDENCE:.0%} CI", "best return",
              f"best {CONFIDENCE:.0%} CI", "final IQM", "frames", "frames/s"]
    if not keys:
        header.insert(0, "group")
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    for group in groups:
        final, final_ci = _mean_ci([r.summary["eval_return_mean"] for r in group.runs])
        best, best_ci = _mean_ci([r.summary["best_eval_return"] for r in group.runs])
        fps = [r.summary["fps"] for r in group.runs if r.summary["fps"] is not None]
        row = [*(_text(group.values[k]) for k in keys),
               ", ".join(f"{r.seed}{'' if r.finished else ' (unfinished)'}" for r in group.runs),
               _num(final), _interval(final_ci), _num(best), _interval(best_ci),
               _num(_iqm([r.summary["eval_return_mean"] for r in group.runs])),
               _range([r.summary["frames"] for r in group.runs]),
               _num(sum(fps) / len(fps), 0) if fps else NO_VALUE]
        if not keys:
            row.insert(0, group.label())
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    return lines


def markdown_report(keys: Sequence[str], groups: Sequence[Group], plot: str | None = None,
                    skipped: Sequence[UnfinishedRun] = ()) -> str:
    """The Markdown report: what was compared, the table, how to read it, the plot's link.

    Args:
        keys, groups: as :func:`group_runs` returns them.
        plot: the plot's path relative to the report (no link when ``None``).
        skipped: the runs left out, each named with its reason.
    """
    runs = [run for group in groups for run in group.runs]
    envs = sorted({run.env for run in runs})
    parents = {run.path.parent for run in runs}
    if len(parents) == 1:  # a sweep's runs: their names in its directory
        where = f"{', '.join(run.path.name for run in runs)} in {_shown(parents.pop())}"
    else:
        where = ", ".join(_shown(run.path) for run in runs)
    lines = [f"# {_plural(len(runs), 'run')} in {_plural(len(groups), 'group')}",
             "", f"Environment{'s' if len(envs) > 1 else ''}: {', '.join(envs)}. Runs: {where}.", ""]
    if keys:
        lines += [f"Groups differ in {', '.join(f'`{k}`' for k in keys)} (keys that follow from a differing "
                  "`<group>.name` are not shown); runs of a group differ only in their seed.", ""]
    else:
        lines += ["All runs have the same config but for their seed.", ""]
    if skipped:
        listed = "; ".join(f"{_shown(run.path)}: {run.reason}" for run in skipped)
        lines += [f"Skipped {_plural(len(skipped), 'run')} with nothing to report: {listed}.", ""]
    unfinished = [run for run in runs if not run.finished]
    if unfinished:
        listed = ", ".join(f"{_shown(run.path)} (frame {run.summary['frames']})" for run in unfinished)
        lines += [f"Unfinished (no summary.json), reported from {'its' if len(unfinished) == 1 else 'their'} "
                  f"evaluation log to the last evaluation: {listed}.", ""]
    lines += _table(keys, groups)
    lines += ["", f"Final and best return: each run's final and best evaluation return (mean over its evaluation "
              f"episodes), averaged over the group's seeds; CI: {CONFIDENCE:.0%} percentile-bootstrap confidence "
              f"interval of that mean ({RESAMPLES} resamples; {NO_VALUE} with one seed; two seeds give only their "
              f"range); final IQM: interquartile mean over seeds ({NO_VALUE} under 3 seeds); frames/s: mean over "
              "seeds."]
    if plot is not None:
        lines += ["", f"![learning curves]({plot})"]
    return "\n".join(lines) + "\n"


def draw_groups(ax, groups: Sequence[Group], labels: Sequence[str] | None = None,
                styles: Sequence[str] | None = None) -> None:
    """On the Matplotlib axes ``ax``: each group's evaluation return against frames, the mean over its
    seeds as a line and the bootstrap interval of that mean shaded, one colour per group.

    Args:
        groups: the groups to draw.
        labels: each group's legend text (default: its :meth:`Group.label`), followed by its seeds' count.
        styles: each group's line style (default: solid).
    """
    labels = [g.label() for g in groups] if labels is None else labels
    styles = ["-"] * len(groups) if styles is None else styles
    from matplotlib import colormaps

    palette = colormaps["tab10" if len(groups) <= 10 else "tab20"]  # a colour of its own for each group
    for i, (group, label, style) in enumerate(zip(groups, labels, styles, strict=True)):
        colour = palette(i % palette.N)
        points = _group_curve(group)
        frames = [p[0] for p in points]
        ax.plot(frames, [p[1] for p in points], marker="o", markersize=3, color=colour, linestyle=style,
                label=f"{label} ({_plural(len(group.runs), 'seed')})")
        shaded = [p for p in points if p[2] is not None]
        if shaded:
            ax.fill_between([p[0] for p in shaded], [p[2] for p in shaded], [p[3] for p in shaded], color=colour,
                            alpha=0.2, linewidth=0)
    ax.set_xlabel("environment frames")
    ax.set_ylabel("evaluation return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_groups(groups: Sequence[Group], path: str | Path) -> None:
    """One PNG of :func:`draw_groups`, titled with the environments."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    draw_groups(ax, groups)
    envs = sorted({run.env for group in groups for run in group.runs})
    ax.set_title(f"{', '.join(envs)}: mean over seeds, shaded {CONFIDENCE:.0%} bootstrap CI", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


# -- command line ----------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, like every other bad input
        raise ReportError(f"{message} (see cc-report --help)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="cc-report",
        description="Compare cc-train runs: a Markdown table and a plot of learning curves, one group per "
                    "configuration, seeds as replicates.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH",
                        help="run directories, or directories holding runs (a multirun directory "
                             "multirun/<date>/<time>)")
    parser.add_argument("--table", metavar="FILE",
                        help="the Markdown report (default: report.md in the one directory given when it is not "
                             "itself a run, else in the current directory)")
    parser.add_argument("--plot", metavar="FILE", help="the learning-curve PNG (default: report.png beside the table)")
    parser.add_argument("--force", action="store_true", help="compare runs of different environments")
    parser.add_argument("--unfinished", action="store_true",
                        help="report the runs without summary.json that did not fail (stopped, killed, running) "
                             "from their evaluation logs, to their last evaluation, marked '(unfinished)'")
    parser.add_argument("--strict", action="store_true",
                        help="refuse runs with nothing to report (unfinished, failed, no evaluation) instead of "
                             "skipping them")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Compare the runs that the command line names; returns the exit status (0, or 2)."""
    try:
        args = _parser().parse_args(argv)
        runs, skipped = [], []
        for path in find_runs(args.paths):
            try:
                runs.append(load_run(path, unfinished=args.unfinished))
                if not runs[-1].finished:
                    print(f"cc-report: {_shown(path)} is unfinished: reported from its evaluation log, to frame "
                          f"{runs[-1].summary['frames']}", file=sys.stderr, flush=True)
            except UnfinishedRun as err:
                if args.strict:
                    raise
                skipped.append(err)
                print(f"cc-report: skipped {_shown(err.path)}: {err.reason}", file=sys.stderr, flush=True)
        if not runs:
            raise ReportError(f"nothing to report: {_plural(len(skipped), 'run')} found, all skipped (above); "
                              "expected at least one finished run with evaluations.")
        envs: dict[str, list[ReportedRun]] = {}
        for run in runs:
            envs.setdefault(run.env, []).append(run)
        if len(envs) > 1 and not args.force:
            listed = "; ".join(f"{env} ({', '.join(_shown(r.path) for r in rs)})" for env, rs in envs.items())
            raise ReportError(f"runs of {len(envs)} environments: {listed}; expected one environment (--force "
                              "compares across environments).")
        keys, groups = group_runs(runs)
        single = Path(args.paths[0])
        base = single if len(args.paths) == 1 and not _is_run(single) else Path.cwd()
        table = Path(args.table) if args.table else base / "report.md"
        plot = Path(args.plot) if args.plot else table.with_suffix(".png")
        for out in (table, plot):
            if not out.parent.is_dir():
                raise ReportError(f"{_shown(out)}: its directory {_shown(out.parent)} does not exist; expected an "
                                  "output path in an existing directory.")
        plot_groups(groups, plot)
        text = markdown_report(keys, groups, os.path.relpath(plot.resolve(), table.resolve().parent), skipped)
        table.write_text(text)
    except ReportError as err:
        print(f"cc-report: error: {one_line(err)}", file=sys.stderr, flush=True)
        return 2
    except OSError as err:  # an output that cannot be written
        print(f"cc-report: error: {err}; expected writable output paths (--table, --plot).", file=sys.stderr)
        return 2
    print(text, end="")
    also = f" ({_plural(len(skipped), 'run')} skipped)" if skipped else ""
    print(f"cc-report: wrote {_shown(table)} and {_shown(plot)}{also}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
