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
by the overrides given now where a resume may change them (:data:`~cc_torchrl.configs.resume_keys.RESUME_FREE`, also in ``--help``);
the run's first command line stays in ``.hydra/run_overrides.yaml``, and every resume's overrides
are added to ``.hydra/resume_history.yaml``.

This module is the entry point, :func:`main`, and imports nothing but the standard library before main()
has installed the signal handlers: a SIGTERM or SIGINT from the process's first moments on stops the run
(with a checkpoint, see :doc:`/exit_statuses`) instead of killing it. The Hydra application (the task
function :func:`train_task`, ``--help``'s :func:`help_text`) is :mod:`cc_torchrl.hydra_app`, imported by main().
The console script is :func:`command`: main(), then the process's end without the interpreter's tear-down.
"""

from __future__ import annotations

import os

from cc_torchrl._lazy import lazy_exports

__all__ = ["main", "command", "train_task", "help_text"]

#: name -> the module it comes from (imported on first use, after main() has installed the signal handlers)
_EXPORTS = {"train_task": "cc_torchrl.hydra_app", "help_text": "cc_torchrl.hydra_app"}

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)


def main() -> None:
    """``cc-train``: Hydra's command line, every user error in one line and its exit status (see the
    module docstring); ``HYDRA_FULL_ERROR=1`` shows the whole error instead."""
    from cc_torchrl.trainers.signals import StopSignals, exit_on_signal  # the standard library only

    # this process's SIGTERM is cc-train's: Ray's C++ core (collector=ray) would install absl's failure-signal
    # handler on it as Ray starts and put the default action back as Ray shuts down, and a SIGTERM then killed
    # the run (-15) before its checkpoint or summary. Ray reads its switch when it is imported; its actors
    # inherit it (a crashed actor is still reported, without absl's stack trace).
    os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")
    with StopSignals():  # first: a signal while Hydra, the schemas and the pipeline are imported stops the run
        try:
            from cc_torchrl.hydra_app import run_command

            run_command()
        except SystemExit as done:  # a signal during the clean-up that follows ends the process with this status
            exit_on_signal(done.code if isinstance(done.code, int) else 0 if done.code is None else 1)
            raise
        exit_on_signal(0)  # (before the handlers above are let go: no moment at the default action between)


def command() -> None:
    """The ``cc-train`` console script (and ``python -m cc_torchrl.train``): :func:`main`, then the process ends
    at once with its status, without the interpreter's tear-down of torch and TorchRL
    (:func:`~cc_torchrl.trainers.signals.end_after`)."""
    from cc_torchrl.trainers.signals import end_after  # the standard library only

    end_after(main)


if __name__ == "__main__":  # python -m cc_torchrl.train: the module's one copy, as cc-train has it
    from cc_torchrl.train import command as _command

    _command()
