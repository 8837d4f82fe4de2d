"""What ``cc-train`` keeps of its runs and sweeps: the Hydra callbacks (``conf/config.yaml`` names them), the
sweep's job records and a run's own files under ``.hydra/``.

What the callbacks learn for the task function and for the command's end lives on one
:class:`Invocation`, which :func:`cc_torchrl.hydra_app.run_command` creates and makes current while it runs: a resumed
run's earlier ``.hydra/`` files (``ResumeRecord``) and where the sweep's jobs leave their outcome
(``SweepReport``). Hydra and OmegaConf only: no torch.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import sys
import tempfile
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path
from typing import ClassVar

from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from cc_torchrl._words import one_line
from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.exits import EXIT_USER_ERROR

# the callbacks (OutputDirCheck, ResumeRecord, SweepReport) are named by their import path in conf/config.yaml
__all__ = ["Invocation", "JobFailed", "RunRecord", "report_line"]

log = logging.getLogger("cc_torchrl")

#: ``.hydra/`` files of a run, as cc-train keeps them
RUN_OVERRIDES, RESUME_HISTORY = "run_overrides.yaml", "resume_history.yaml"


def report_line(message: str, *, file_too: bool = True) -> None:
    """One line on stderr, and the same line in the run's log file (not twice on the console)."""
    line = one_line(message)
    print(f"cc-train: {line}", file=sys.stderr, flush=True)
    if not file_too:
        return
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, line, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


class Invocation:
    """One ``cc-train`` command's record: what its callbacks learn for its task function and for its end.

    :func:`cc_torchrl.hydra_app.run_command` creates one and makes it current (:meth:`active`) while it runs; a run that
    Hydra starts some other way (the task function called by itself) gets one of its own on first use
    (:meth:`current`). Nothing of one command reaches the next.
    """

    _current: ClassVar[Invocation | None] = None

    def __init__(self) -> None:
        #: what a resumed run's ``.hydra/`` held before Hydra wrote this command's files over it
        self.previous: dict[str, str] = {}
        #: where the jobs of the sweep leave their outcome (``<sweep dir>/.jobs/<num>.json``); ``None``: no sweep
        self.sweep_jobs: Path | None = None
        #: the sweep's own command line: a job's overrides not in it are the job's own
        self.sweep_task: list[str] = []

    @classmethod
    def current(cls) -> Invocation:
        """The command's record (a new one where no command made one current)."""
        if cls._current is None:
            cls._current = cls()
        return cls._current

    @contextlib.contextmanager
    def active(self) -> Iterator[Invocation]:
        """This record as the current one, until the command ends."""
        before, Invocation._current = Invocation._current, self
        try:
            yield self
        finally:
            Invocation._current = before

    def sweep_outcome(self) -> int | None:
        """Report the sweep's failed jobs; the exit status of the first, or ``None`` outside a sweep."""
        if self.sweep_jobs is None:
            return None
        records = sorted((json.loads(p.read_text()) for p in self.sweep_jobs.glob("*.json")), key=lambda r: r["num"])
        failed = [r for r in records if r["code"]]
        if not failed:
            return None
        common = set(self.sweep_task)  # the sweep's, not the job's
        for r in failed:
            own = [o for o in r["overrides"] if o not in common]
            report_line(f"job {r['num']} ({' '.join(own) or 'no overrides'}) failed with exit {r['code']} "
                        f"in {r['dir']}: {r['error']}", file_too=False)
        numbers = ", ".join(str(r["num"]) for r in failed)
        report_line(f"error: {len(failed)} of {len(records)} sweep jobs failed (job {numbers}); "
                    f"exit {failed[0]['code']}, the first failed job's.", file_too=False)
        return int(failed[0]["code"])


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
            reason = err.strerror or one_line(err)
            report_line(f"error: {key}={str(path)!r} is not writable ({type(err).__name__}: {reason}); expected a "
                        "directory cc-train can create and write to.", file_too=False)
            sys.exit(EXIT_USER_ERROR)

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.sweep.dir")


class ResumeRecord(Callback):
    """Before Hydra writes ``.hydra/`` for a ``resume=true`` run: what the run's files hold, so that
    the run keeps its own config and command line (:attr:`Invocation.previous`)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        previous = Invocation.current().previous
        previous.clear()
        subdir = config.hydra.output_subdir
        if not config.get("resume") or subdir is None:
            return
        where = Path(str(config.hydra.run.dir)) / str(subdir)
        for name in ("config.yaml", "overrides.yaml", RUN_OVERRIDES):
            if (where / name).is_file():
                previous[name] = (where / name).read_text()


class SweepReport(Callback):
    """A sweep's jobs each leave their outcome (exit status, directory, overrides, error), which
    :meth:`Invocation.sweep_outcome` reports at the end; works whichever launcher runs the jobs, here or in other
    processes."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        jobs = Path(str(config.hydra.sweep.dir)) / ".jobs"
        shutil.rmtree(jobs, ignore_errors=True)  # an earlier sweep's, in the same directory
        invocation = Invocation.current()
        invocation.sweep_jobs = jobs
        # the sweep's own command line: a job's overrides not in it are the job's own (the values a launcher or
        # a sweeper such as Optuna's chose for it)
        invocation.sweep_task = list(config.hydra.overrides.task)

    def on_job_end(self, config: DictConfig, job_return, **kwargs) -> None:
        from hydra.core.utils import JobStatus

        hc = job_return.hydra_cfg.hydra if job_return.hydra_cfg is not None else config.hydra
        if hc.mode != RunMode.MULTIRUN:
            return
        failure = job_return._return_value if job_return.status == JobStatus.FAILED else None
        code = 0 if failure is None else failure.code if isinstance(failure, JobFailed) else 1
        error = None if failure is None else (failure.message if isinstance(failure, JobFailed)
                                              else f"{type(failure).__name__}: {one_line(failure)}")
        # the sweep directory as the launcher placed this job in it: hc.sweep.dir would be resolved again
        # now, and the default's ${now:...} would then name a later second's directory
        out = Path(str(hc.runtime.output_dir))
        depth = len(Path(str(hc.sweep.subdir)).parts)
        jobs = (out.parents[depth - 1] if depth else out) / ".jobs"
        jobs.mkdir(parents=True, exist_ok=True)
        record = {"num": int(hc.job.num), "overrides": list(job_return.overrides or []),
                  "dir": str(hc.runtime.output_dir), "code": code, "error": error}
        (jobs / f"{int(hc.job.num)}.json").write_text(json.dumps(record))


class JobFailed(Exception):
    """A sweep job's error, already reported on its own line; its exit status is ``code``."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(code, message)
        self.code, self.message = code, message

    def __str__(self) -> str:
        return f"exit {self.code}: {self.message}"


# -- a run's record of itself -------------------------------------------------------------------


class RunRecord:
    """The run's own files under ``.hydra/``: the first command line (``run_overrides.yaml``), Hydra's
    ``config.yaml`` and ``overrides.yaml`` kept the run's on resume, and each resume in
    ``resume_history.yaml``.

    Args:
        hydra_cfg: the job's Hydra config.
        previous: what the run's ``.hydra/`` held before Hydra wrote this command's files
            (:attr:`Invocation.previous`).
    """

    def __init__(self, hydra_cfg: DictConfig, previous: dict[str, str]) -> None:
        subdir = hydra_cfg.output_subdir
        self.dir = None if subdir is None else Path(hydra_cfg.runtime.output_dir) / str(subdir)
        self.overrides = [str(o) for o in hydra_cfg.overrides.task]
        self.config_name = hydra_cfg.job.config_name
        self.previous = previous
        self.pending: dict | None = None

    def start(self) -> None:
        if self.dir is None:
            return
        (self.dir / RUN_OVERRIDES).write_text(OmegaConf.to_yaml(OmegaConf.create(self.overrides)))
        (self.dir / RESUME_HISTORY).unlink(missing_ok=True)  # a new run in the directory: a new history

    def resume(self, cfg: DictConfig, run_dir: Path) -> DictConfig:
        from hydra import compose

        from cc_torchrl.trainers.resume import resume_point, resumed_config

        previous = self.previous
        if self.dir is not None:  # the run's own files back, whatever happens next
            kept = self.dir / RUN_OVERRIDES  # Hydra never writes it: a sweep's job has it too
            first = previous.get(RUN_OVERRIDES) or (kept.read_text() if kept.is_file() else None) or previous.get(
                "overrides.yaml")
            if first is not None:
                (self.dir / RUN_OVERRIDES).write_text(first)
                (self.dir / "overrides.yaml").write_text(first)
            if "config.yaml" in previous:
                (self.dir / "config.yaml").write_text(previous["config.yaml"])
        path, state = resume_point(cfg, run_dir, warn=False)  # the loop names damaged ones, once
        saved = state.get("config") or (OmegaConf.to_container(OmegaConf.create(previous["config.yaml"]))
                                        if "config.yaml" in previous else None)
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
