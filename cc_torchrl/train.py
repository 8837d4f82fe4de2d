"""``cc-train``: the Hydra entry point (also ``python -m cc_torchrl.train``).

Examples::

    cc-train                                   # SAC on Pendulum-v1
    cc-train loss=sd3 replay=prioritized env=hopper
    cc-train -m loss=td3,sac seed=0,1,2        # a sweep
    cc-train resume=true hydra.run.dir=outputs/<date>/<time>   # continue a stopped run

Exit status: 0 when the run completes, or when SIGTERM stopped it after a final checkpoint;
2 for a user error (a config value, the environment, ``resume=true`` with nothing to resume),
reported as one line without a traceback (``HYDRA_FULL_ERROR=1`` shows it) and before anything
is written; 3 when a NaN or Inf loss or gradient stopped the run; 130 after SIGINT (Ctrl-C),
which also writes a final checkpoint first.
"""

from __future__ import annotations

import logging
import os
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from cc_torchrl.configs import register_configs
from cc_torchrl.configs.schema import ConfigError

log = logging.getLogger("cc_torchrl")

register_configs()

#: exit status per outcome (see the module docstring)
EXIT_USER_ERROR, EXIT_NON_FINITE, EXIT_SIGINT = 2, 3, 130


def _report(message: str) -> None:
    """One line on stderr, and the same line in the run's log file (not twice on the console)."""
    line = " ".join(message.split())
    print(f"cc-train: {line}", file=sys.stderr, flush=True)
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, line, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


@hydra.main(version_base="1.3", config_path="pkg://cc_torchrl.conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """Train one configuration; returns the final evaluation return (for sweepers)."""
    import signal

    from cc_torchrl.envs import EnvError
    from cc_torchrl.trainers.loop import TrainingInterrupted, train
    from cc_torchrl.trainers.update import NonFiniteError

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
    except (ConfigError, EnvError, NonFiniteError) as err:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        _report(f"error: {err}")
        sys.exit(EXIT_NON_FINITE if isinstance(err, NonFiniteError) else EXIT_USER_ERROR)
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
