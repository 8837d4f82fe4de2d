"""``cc-train``'s Hydra application: the task function :func:`train_task`, ``--help`` (:func:`help_text`) and
the command around them (:func:`run_command`), which :func:`cc_torchrl.train.main` runs.

:mod:`cc_torchrl.compose_errors` words Hydra's and OmegaConf's errors in one line, and
:mod:`cc_torchrl.run_records` keeps the runs' and sweeps' records (the callbacks ``conf/config.yaml`` names).
"""


from __future__ import annotations

import logging
import os
import sys
import textwrap
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

from cc_torchrl._words import one_line
from cc_torchrl.compose_errors import compose_error
from cc_torchrl.configs import register_configs
from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.configs.resume_keys import free_text
# the exit status per outcome, defined once (its table is also in --help and the docs)
from cc_torchrl.exits import (EXIT_ENV_CRASH, EXIT_NON_FINITE, EXIT_OUTPUT, EXIT_SIGINT, EXIT_USER_ERROR,
                              exit_statuses_text)
from cc_torchrl.run_records import Invocation, JobFailed, RunRecord, report_line

__all__ = ["run_command", "train_task", "help_text"]

log = logging.getLogger("cc_torchrl")


def _resume_text(width: int = 100) -> str:
    """What a resume may change, for ``cc-train --help``."""
    text = f"With resume=true, {free_text().removeprefix('on resume ')}; every other key is the checkpoint's."
    return textwrap.fill(text, width=width)


register_configs()
OmegaConf.register_new_resolver("cc.exit_statuses", exit_statuses_text, replace=True)  # for --help's header
OmegaConf.register_new_resolver("cc.resume_free", _resume_text, replace=True)  # for --help's footer

#: the user's own ``HYDRA_FULL_ERROR``, for this process and the ones it starts (:func:`run_command` has Hydra
#: raise every error, so that each one is reported here, in one line)
_FULL_ERROR = "CC_TRAIN_FULL_ERROR"


def _full_error() -> bool:
    return os.environ.get(_FULL_ERROR, os.environ.get("HYDRA_FULL_ERROR")) == "1"


# -- the entry points ---------------------------------------------------------------------------


@hydra.main(version_base="1.3", config_path="pkg://cc_torchrl.conf", config_name="config")
def train_task(cfg: DictConfig) -> float:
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
    record = RunRecord(hydra_cfg, Invocation.current().previous)
    try:
        if cfg.resume:
            cfg = record.resume(cfg, run_dir)
        else:
            record.start()
        summary = train(cfg, run_dir)
    except TrainingInterrupted as stop:
        record.commit()
        report_line(str(stop))
        sys.exit(0 if stop.signum == signal.SIGTERM else EXIT_SIGINT)
    except KeyboardInterrupt:
        report_line("interrupted (Ctrl-C twice, or before training started); run again with resume=true to continue "
                "from the newest checkpoint, if any.")
        sys.exit(EXIT_SIGINT)
    except tuple(codes) as err:
        code = next(code for kind, code in codes.items() if isinstance(err, kind))
        if code != EXIT_USER_ERROR:
            record.commit()
        if _full_error():
            raise
        report_line(f"error: {err}")
        if multirun:  # the sweep goes on; the job is reported as failed at its end
            raise JobFailed(code, one_line(err)) from None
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


def run_command() -> None:
    """The command that :func:`cc_torchrl.train.main` runs, with the signal handlers it installed first: one
    :class:`~cc_torchrl.run_records.Invocation` current while it runs (none of an earlier command in the process),
    Hydra's command line with every user error in one line and its exit status (``HYDRA_FULL_ERROR=1`` shows
    the whole error instead)."""
    with Invocation().active() as invocation:
        _command(invocation)


def _command(invocation: Invocation) -> None:
    request = _help_request(sys.argv[1:])
    if request is not None:
        try:
            text = help_text(request[0], resolve=request[1])
        except Exception as err:  # noqa: BLE001 - a compose error, in one line as on any other command line
            message = None if _full_error() else compose_error(err)
            if message is None:
                raise
            report_line(f"error: {message}", file_too=False)
            sys.exit(EXIT_USER_ERROR)
        try:
            print(text, flush=True)
        except BrokenPipeError:  # cc-train --help | head: the reader stopped reading, and has what it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (no second error as Python exits)
        return
    os.environ.setdefault(_FULL_ERROR, "1" if os.environ.get("HYDRA_FULL_ERROR") == "1" else "0")
    user_value = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises instead of printing its own block and exiting 1
    from cc_torchrl.trainers.signals import StopSignals  # the standard library only: no wait for torch

    try:
        with StopSignals.current():  # main()'s, active from the process's start: a signal stops the run
            train_task()
        # a sweeper that tolerates failed trials (Optuna's max_failure_rate) returns
        code = invocation.sweep_outcome()
        if code is not None:
            sys.exit(code)
    except Exception as err:  # noqa: BLE001 - every error ends here: reported in one line, or re-raised
        code = invocation.sweep_outcome()
        if code is not None:
            if _full_error() and not isinstance(err, JobFailed):
                raise
            sys.exit(code)
        message = None if _full_error() else compose_error(err)
        if message is None:
            raise
        report_line(f"error: {message}", file_too=False)
        sys.exit(EXIT_USER_ERROR)
    finally:
        if user_value is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = user_value
