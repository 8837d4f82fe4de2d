"""``cc-train``: the Hydra entry point (also ``python -m cc_torchrl.train``).

Examples::

    cc-train                                   # SAC on Pendulum-v1
    cc-train loss=sd3 replay=prioritized env=hopper
    cc-train -m loss=td3,sac seed=0,1,2        # a sweep
    cc-train resume=true hydra.run.dir=outputs/<date>/<time>   # continue a stopped run, with its own config
    cc-train resume=true hydra.run.dir=... optim.lr=1e-4       # ... with a lower learning rate

Exit status: one per outcome, in :data:`cc_torchrl.exits.EXIT_STATUSES` (also in ``--help``).
A user error (a config value, the environment, an output directory that cannot be written,
``resume=true`` with nothing intact to resume, or an error Hydra finds while composing the config)
is reported as one line without a traceback (``HYDRA_FULL_ERROR=1`` shows it) and before anything
is written.

A sweep (``-m``) runs every job; the failed ones are listed at the end, with their exit status and
directory, and the sweep exits with the status of the first failed job.

``resume=true`` trains on with the run's own config (the newest intact checkpoint's), changed only
by the overrides given now where a resume may change them (:data:`~cc_torchrl.trainers.resume.RESUME_FREE`);
the run's first command line stays in ``.hydra/run_overrides.yaml``, and every resume's overrides
are added to ``.hydra/resume_history.yaml``.
"""

from __future__ import annotations

import difflib
import json
import logging
import os
import re
import shutil
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

from cc_torchrl.configs import register_configs
from cc_torchrl.configs.errors import ConfigError
# the exit status per outcome, defined once (its table is also in --help and the docs)
from cc_torchrl.exits import (EXIT_ENV_CRASH, EXIT_NON_FINITE, EXIT_OUTPUT, EXIT_SIGINT, EXIT_USER_ERROR,
                              exit_statuses_text)

__all__ = ["main", "run", "help_text", "compose_error", "JobFailed"]

log = logging.getLogger("cc_torchrl")

register_configs()
OmegaConf.register_new_resolver("cc.exit_statuses", exit_statuses_text, replace=True)  # for --help's header

#: the user's own ``HYDRA_FULL_ERROR``, for this process and the ones it starts (:func:`main` has Hydra
#: raise every error, so that each one is reported here, in one line)
_FULL_ERROR = "CC_TRAIN_FULL_ERROR"

#: ``.hydra/`` files of a run, as cc-train keeps them
RUN_OVERRIDES, RESUME_HISTORY = "run_overrides.yaml", "resume_history.yaml"


def _full_error() -> bool:
    return os.environ.get(_FULL_ERROR, os.environ.get("HYDRA_FULL_ERROR")) == "1"


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _report(message: str, *, file_too: bool = True) -> None:
    """One line on stderr, and the same line in the run's log file (not twice on the console)."""
    line = _one_line(message)
    print(f"cc-train: {line}", file=sys.stderr, flush=True)
    if not file_too:
        return
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, line, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


# -- errors found while composing ---------------------------------------------------------------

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
        reason = _one_line(_no_links(err.message))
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
        import dataclasses

        if dataclasses.is_dataclass(schema):
            keys = [f.name for f in dataclasses.fields(schema)]
            where = f"{parent} ({schema.__name__})" if parent else "the config"
            return (f"{cause.full_key} is not a key of {where}; expected one of {', '.join(keys)}"
                    f"{_did_you_mean(key, keys, f'{parent}.' if parent else '')}.")
        return f"{cause.full_key} is not a key of {parent or 'the config'}; expected an existing key."
    if isinstance(err, (ConfigCompositionException, HydraException, OmegaConfBaseException)):
        text = _one_line(_no_links(str(err)))
        if cause is not err:
            text += f" ({_one_line(_no_links(str(cause.msg if hasattr(cause, 'msg') else cause)))})"
        return text
    return None


# -- callbacks ----------------------------------------------------------------------------------


class OutputDirCheck(Callback):
    """Before Hydra writes anything: the run (or sweep) directory must be one cc-train can create and write
    to; otherwise one line and exit 2 (Hydra's own error would be a traceback)."""

    def _check(self, config: DictConfig, key: str) -> None:
        path = Path(str(OmegaConf.select(config, key)))
        try:
            path.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=path):
                pass
        except OSError as err:
            reason = err.strerror or _one_line(err)
            _report(f"error: {key}={str(path)!r} is not writable ({type(err).__name__}: {reason}); expected a "
                    "directory cc-train can create and write to.", file_too=False)
            sys.exit(EXIT_USER_ERROR)

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.sweep.dir")


#: what a resumed run's ``.hydra/`` held before Hydra wrote this invocation's files over it
_PREVIOUS: dict[str, str] = {}


class ResumeRecord(Callback):
    """Before Hydra writes ``.hydra/`` for a ``resume=true`` run: what the run's files hold, so that
    the run keeps its own config and command line."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        _PREVIOUS.clear()
        subdir = config.hydra.output_subdir
        if not config.get("resume") or subdir is None:
            return
        where = Path(str(config.hydra.run.dir)) / str(subdir)
        for name in ("config.yaml", "overrides.yaml", RUN_OVERRIDES):
            if (where / name).is_file():
                _PREVIOUS[name] = (where / name).read_text()


#: where the jobs of the sweep in progress leave their outcome (``<sweep dir>/.jobs/<num>.json``)
_SWEEP: dict[str, Path] = {}


class SweepReport(Callback):
    """A sweep's jobs each leave their outcome (exit status, directory, overrides, error), which
    :func:`main` reports at the end; works whichever launcher runs the jobs, here or in other processes."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        jobs = Path(str(config.hydra.sweep.dir)) / ".jobs"
        shutil.rmtree(jobs, ignore_errors=True)  # an earlier sweep's, in the same directory
        _SWEEP["jobs"] = jobs
        # the sweep's own command line: a job's overrides not in it are the job's own (the values a launcher or
        # a sweeper such as Optuna's chose for it)
        _SWEEP["task"] = list(config.hydra.overrides.task)

    def on_job_end(self, config: DictConfig, job_return, **kwargs) -> None:
        from hydra.core.utils import JobStatus

        hc = job_return.hydra_cfg.hydra if job_return.hydra_cfg is not None else config.hydra
        if hc.mode != RunMode.MULTIRUN:
            return
        failure = job_return._return_value if job_return.status == JobStatus.FAILED else None
        code = 0 if failure is None else failure.code if isinstance(failure, JobFailed) else 1
        error = None if failure is None else (failure.message if isinstance(failure, JobFailed)
                                              else f"{type(failure).__name__}: {_one_line(failure)}")
        # the sweep directory as the launcher placed this job in it: hc.sweep.dir would be resolved again
        # now, and the default's ${now:...} would then name a later second's directory
        out = Path(str(hc.runtime.output_dir))
        depth = len(Path(str(hc.sweep.subdir)).parts)
        jobs = (out.parents[depth - 1] if depth else out) / ".jobs"
        jobs.mkdir(parents=True, exist_ok=True)
        record = {"num": int(hc.job.num), "overrides": list(job_return.overrides or []),
                  "dir": str(hc.runtime.output_dir), "code": code, "error": error}
        (jobs / f"{int(hc.job.num)}.json").write_text(json.dumps(record))


def _sweep_outcome() -> int | None:
    """Report the sweep's failed jobs; the exit status of the first, or ``None`` outside a sweep."""
    jobs = _SWEEP.get("jobs")
    if jobs is None:
        return None
    records = sorted((json.loads(p.read_text()) for p in jobs.glob("*.json")), key=lambda r: r["num"])
    failed = [r for r in records if r["code"]]
    if not failed:
        return None
    common = set(_SWEEP.get("task", ()))  # the sweep's, not the job's
    for r in failed:
        own = [o for o in r["overrides"] if o not in common]
        _report(f"job {r['num']} ({' '.join(own) or 'no overrides'}) failed with exit {r['code']} "
                f"in {r['dir']}: {r['error']}", file_too=False)
    numbers = ", ".join(str(r["num"]) for r in failed)
    _report(f"error: {len(failed)} of {len(records)} sweep jobs failed (job {numbers}); "
            f"exit {failed[0]['code']}, the first failed job's.", file_too=False)
    return int(failed[0]["code"])


class JobFailed(Exception):
    """A sweep job's error, already reported on its own line; its exit status is ``code``."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(code, message)
        self.code, self.message = code, message

    def __str__(self) -> str:
        return f"exit {self.code}: {self.message}"


# -- a run's record of itself -------------------------------------------------------------------


class _RunRecord:
    """The run's own files under ``.hydra/``: the first command line (``run_overrides.yaml``), Hydra's
    ``config.yaml`` and ``overrides.yaml`` kept the run's on resume, and each resume in
    ``resume_history.yaml``."""

    def __init__(self, hydra_cfg: DictConfig) -> None:
        subdir = hydra_cfg.output_subdir
        self.dir = None if subdir is None else Path(hydra_cfg.runtime.output_dir) / str(subdir)
        self.overrides = [str(o) for o in hydra_cfg.overrides.task]
        self.config_name = hydra_cfg.job.config_name
        self.pending: dict | None = None

    def start(self) -> None:
        if self.dir is None:
            return
        (self.dir / RUN_OVERRIDES).write_text(OmegaConf.to_yaml(OmegaConf.create(self.overrides)))
        (self.dir / RESUME_HISTORY).unlink(missing_ok=True)  # a new run in the directory: a new history

    def resume(self, cfg: DictConfig, run_dir: Path) -> DictConfig:
        from hydra import compose

        from cc_torchrl.trainers.resume import resume_point, resumed_config

        if self.dir is not None:  # the run's own files back, whatever happens next
            kept = self.dir / RUN_OVERRIDES  # Hydra never writes it: a sweep's job has it too
            first = _PREVIOUS.get(RUN_OVERRIDES) or (kept.read_text() if kept.is_file() else None) or _PREVIOUS.get(
                "overrides.yaml")
            if first is not None:
                (self.dir / RUN_OVERRIDES).write_text(first)
                (self.dir / "overrides.yaml").write_text(first)
            if "config.yaml" in _PREVIOUS:
                (self.dir / "config.yaml").write_text(_PREVIOUS["config.yaml"])
        path, state = resume_point(cfg, run_dir, warn=False)  # the loop names damaged ones, once
        saved = state.get("config") or (OmegaConf.to_container(OmegaConf.create(_PREVIOUS["config.yaml"]))
                                        if "config.yaml" in _PREVIOUS else None)
        if not saved:
            raise ConfigError(f"resume=true but {path} holds no config (and the run's .hydra/config.yaml is gone); "
                              "expected a checkpoint cc-train wrote (or resume=false to start over).")
        now = [o for o in self.overrides if not o.split("=", 1)[0].lstrip("+~").startswith("resume")]
        defaults = compose(config_name=self.config_name, overrides=[])
        merged, applied = resumed_config(saved, cfg, now, defaults, path)
        for key, (old, new) in applied.items():
            log.info("resume: %s=%s (was %s)", key, _yaml_value(new), _yaml_value(old))
        total = merged.collector.total_frames
        key = "env.default_frames" if total is None else "collector.total_frames"
        total = merged.env.default_frames if total is None else total
        if int(state["frames"]) >= int(total):
            log.warning("resume: the run already has its %s=%d frames; nothing to train (set a larger %s to train on)",
                        key, total, key if key == "collector.total_frames" else "collector.total_frames")
        if self.dir is not None:
            (self.dir / "config.yaml").write_text(OmegaConf.to_yaml(merged))
        self.pending = {"time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                        "checkpoint": str(path), "from_frames": int(state["frames"]), "overrides": now,
                        "applied": {k: {"from": old, "to": new} for k, (old, new) in applied.items()}}
        return merged

    def commit(self) -> None:
        """Add the resume to ``resume_history.yaml`` (once it has run: a refused one is not history)."""
        if self.dir is None or self.pending is None:
            return
        path = self.dir / RESUME_HISTORY
        history = OmegaConf.to_container(OmegaConf.load(path)) if path.is_file() else []
        history.append(self.pending)
        path.write_text(OmegaConf.to_yaml(OmegaConf.create(history)))
        self.pending = None


def _yaml_value(value) -> str:
    return "null" if value is None else json.dumps(value) if isinstance(value, (list, str)) else str(value)


# -- the entry points ---------------------------------------------------------------------------


@hydra.main(version_base="1.3", config_path="pkg://cc_torchrl.conf", config_name="config")
def run(cfg: DictConfig) -> float:
    """Train one configuration (one job of a sweep); returns the final evaluation return (for sweepers)."""
    import signal

    from cc_torchrl.console import quiet_dependencies

    quiet_dependencies()

    from cc_torchrl.envs import EnvError
    from cc_torchrl.trainers.faults import EnvCrashError, NonFiniteDataError, OutputError, WorkerDiedError
    from cc_torchrl.trainers.loop import TrainingInterrupted, train
    from cc_torchrl.trainers.timing import shares_text
    from cc_torchrl.trainers.update import NonFiniteError

    codes = {ConfigError: EXIT_USER_ERROR, EnvError: EXIT_USER_ERROR, NonFiniteError: EXIT_NON_FINITE,
             NonFiniteDataError: EXIT_NON_FINITE, EnvCrashError: EXIT_ENV_CRASH, WorkerDiedError: EXIT_ENV_CRASH,
             OutputError: EXIT_OUTPUT}

    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    multirun = hydra_cfg.mode == RunMode.MULTIRUN
    record = _RunRecord(hydra_cfg)
    try:
        if cfg.resume:
            cfg = record.resume(cfg, run_dir)
        else:
            record.start()
        summary = train(cfg, run_dir)
    except TrainingInterrupted as stop:
        record.commit()
        _report(str(stop))
        sys.exit(0 if stop.signum == signal.SIGTERM else EXIT_SIGINT)
    except KeyboardInterrupt:
        _report("interrupted (Ctrl-C twice, or before training started); run again with resume=true to continue "
                "from the newest checkpoint, if any.")
        sys.exit(EXIT_SIGINT)
    except tuple(codes) as err:
        code = next(code for kind, code in codes.items() if isinstance(err, kind))
        if code != EXIT_USER_ERROR:
            record.commit()
        if _full_error():
            raise
        _report(f"error: {err}")
        if multirun:  # the sweep goes on; the job is reported as failed at its end
            raise JobFailed(code, _one_line(err)) from None
        sys.exit(code)
    record.commit()
    log.info(
        "done: %d frames in %.0f s (%s), evaluation return %.1f; results in %s",
        summary["frames"],
        summary["wall_time_s"],
        shares_text(summary["phase_seconds"], summary["wall_time_s"]),
        summary["eval_return_mean"],
        run_dir,
    )
    return summary["eval_return_mean"]


def help_text(overrides: list[str], *, resolve: bool = False) -> str:
    """``cc-train --help``: the ``hydra.help`` template (``conf/config.yaml``) filled in with the config
    that ``overrides`` compose.

    Hydra's own ``--help`` lists every config group, the schemas' and its own nested ones, before it
    fills in the template, and spends seconds on it; this composes the config once and lists only the
    groups a user picks options from. Nothing heavier than Hydra is imported.
    """
    import string

    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides, return_hydra_config=True)
        template = cfg.hydra.help.template  # its ${cc.groups:} reads the groups while Hydra is initialized
    with open_dict(cfg):
        del cfg["hydra"]
    return string.Template(template).safe_substitute(CONFIG=OmegaConf.to_yaml(cfg, resolve=resolve))


def _help_request(argv: list[str]) -> tuple[list[str], bool] | None:
    """``(overrides, --resolve)`` when ``argv`` asks for cc-train's help and nothing else of Hydra's flags."""
    if not {"--help", "-h"} & set(argv):
        return None
    rest = [a for a in argv if a not in ("--help", "-h", "--resolve")]
    if any(a.startswith("-") for a in rest):  # another of Hydra's flags: Hydra's own help path
        return None
    return rest, "--resolve" in argv


def main() -> None:
    """``cc-train``: Hydra's command line, every user error in one line and its exit status (see the
    module docstring); ``HYDRA_FULL_ERROR=1`` shows the whole error instead."""
    _PREVIOUS.clear()  # an earlier call's, where main() runs more than once in one process (the tests)
    _SWEEP.clear()
    request = _help_request(sys.argv[1:])
    if request is not None:
        try:
            text = help_text(request[0], resolve=request[1])
        except Exception as err:  # noqa: BLE001 - a compose error, in one line as on any other command line
            message = None if _full_error() else compose_error(err)
            if message is None:
                raise
            _report(f"error: {message}", file_too=False)
            sys.exit(EXIT_USER_ERROR)
        print(text)
        return
    os.environ.setdefault(_FULL_ERROR, "1" if os.environ.get("HYDRA_FULL_ERROR") == "1" else "0")
    user_value = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises instead of printing its own block and exiting 1
    from cc_torchrl.trainers.signals import StopSignals  # the standard library only: no wait for torch

    try:
        with StopSignals():  # before the pipeline is imported: a signal from here on stops the run, not the process
            run()
        code = _sweep_outcome()  # a sweeper that tolerates failed trials (Optuna's max_failure_rate) returns
        if code is not None:
            sys.exit(code)
    except Exception as err:  # noqa: BLE001 - every error ends here: reported in one line, or re-raised
        code = _sweep_outcome()
        if code is not None:
            if _full_error() and not isinstance(err, JobFailed):
                raise
            sys.exit(code)
        message = None if _full_error() else compose_error(err)
        if message is None:
            raise
        _report(f"error: {message}", file_too=False)
        sys.exit(EXIT_USER_ERROR)
    finally:
        if user_value is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = user_value


if __name__ == "__main__":  # python -m cc_torchrl.train: the module's one copy, which the callbacks also use
    from cc_torchrl.train import main as _main

    _main()
