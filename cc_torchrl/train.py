"""``cc-train``: the Hydra entry point (also ``python -m cc_torchrl.train``).

Examples::

    cc-train                                   # SAC on Pendulum-v1
    cc-train loss=sd3 replay=prioritized env=hopper
    cc-train -m loss=td3,sac seed=0,1,2        # a sweep
    cc-train resume=true hydra.run.dir=outputs/<date>/<time>   # continue a stopped run

Exit status: 0 when the run completes, or when SIGTERM stopped it after a final checkpoint;
2 for a user error (a config value, the environment, an output directory that cannot be
written, ``resume=true`` with nothing intact to resume), reported as one line without a
traceback (``HYDRA_FULL_ERROR=1`` shows it) and before anything is written; 3 when a NaN or Inf
loss or gradient, or a NaN or Inf observation or reward from the environment, stopped the run
(the last checkpoint holds no trace of it); 4 when the environment raised or a collector worker
died mid-run (a checkpoint of the progress so far is written first); 5 when the run directory
could not be written mid-run (a full disk: everything written before is kept); 130 after
SIGINT (Ctrl-C), which also writes a final checkpoint first.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from cc_torchrl.configs import register_configs
from cc_torchrl.configs.schema import ConfigError

log = logging.getLogger("cc_torchrl")

register_configs()

#: exit status per outcome (see the module docstring)
EXIT_USER_ERROR, EXIT_NON_FINITE, EXIT_ENV_CRASH, EXIT_OUTPUT, EXIT_SIGINT = 2, 3, 4, 5, 130


def _report(message: str) -> None:
    """One line on stderr, and the same line in the run's log file (not twice on the console)."""
    line = " ".join(message.split())
    print(f"cc-train: {line}", file=sys.stderr, flush=True)
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, line, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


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
            reason = err.strerror or " ".join(str(err).split())
            _report(f"error: {key}={str(path)!r} is not writable ({type(err).__name__}: {reason}); expected a "
                    "directory cc-train can create and write to.")
            sys.exit(EXIT_USER_ERROR)

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config, "hydra.sweep.dir")


@hydra.main(version_base="1.3", config_path="pkg://cc_torchrl.conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """Train one configuration; returns the final evaluation return (for sweepers)."""
    import signal

    from cc_torchrl.envs import EnvError
    from cc_torchrl.trainers.loop import TrainingInterrupted, train
    from cc_torchrl.trainers.faults import EnvCrashError, NonFiniteDataError, OutputError, WorkerDiedError
    from cc_torchrl.trainers.update import NonFiniteError

    codes = {ConfigError: EXIT_USER_ERROR, EnvError: EXIT_USER_ERROR, NonFiniteError: EXIT_NON_FINITE,
             NonFiniteDataError: EXIT_NON_FINITE, EnvCrashError: EXIT_ENV_CRASH, WorkerDiedError: EXIT_ENV_CRASH,
             OutputError: EXIT_OUTPUT}

    run_dir = HydraConfig.get().runtime.output_dir
    try:
        summary = train(cfg, run_dir)
    except TrainingInterrupted as stop:
        _report(str(stop))
        sys.exit(0 if stop.signum == signal.SIGTERM else EXIT_SIGINT)
    except KeyboardInterrupt:
        _report("interrupted (Ctrl-C twice, or before training started); run again with resume=true to continue "
                "from the newest checkpoint, if any.")
        sys.exit(EXIT_SIGINT)
    except tuple(codes) as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _report(f"error: {err}")
        sys.exit(next(code for kind, code in codes.items() if isinstance(err, kind)))
    log.info(
        "done: %d frames in %.0f s, evaluation return %.1f; results in %s",
        summary["frames"],
        summary["wall_time_s"],
        summary["eval_return_mean"],
        run_dir,
    )
    return summary["eval_return_mean"]


if __name__ == "__main__":
    main()
