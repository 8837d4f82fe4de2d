"""``cc-train`` as a user runs it, for the tests: in this process (:func:`cc_train`), or in a process of
its own (:func:`run_process`, and for ``cc-train`` and ``python -m`` :func:`cc_train_process` and
:func:`python_m`; :func:`cc_train_cmd` and :func:`cli_env` for a ``Popen`` the test signals or kills).

A process of its own costs the imports (several seconds); only the tests of signals, collector
workers, launchers that start processes and the console scripts themselves need one. Elsewhere
:func:`cc_train` runs ``python -m cc_torchrl.train <args>`` in this process: the same ``main()``
with the same ``sys.argv``, current directory and environment variables, its stdout and stderr
captured (file descriptors included), its exit status that of ``sys.exit`` (1 and the traceback on
stderr for an exception that escapes, as Python does) and, once it returns, the state of this process
put back as it was: environment variables, current directory, ``sys.argv`` and ``sys.path``, loggers
and their handlers, signal handlers, warning filters, Hydra's global state and the random generators.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
import runpy
import signal
import subprocess
import sys
import tempfile
import traceback
import warnings
from pathlib import Path

import numpy as np
import torch

__all__ = ["ROOT", "cc_train", "run_process", "cc_train_process", "python_m", "cc_train_cmd", "cli_env"]

ROOT = Path(__file__).resolve().parents[1]


# -- in a process of its own ----------------------------------------------------------------------


def cli_env(**extra: str) -> dict[str, str]:
    """The environment of a ``cc-train`` process: this checkout importable (for the test environments),
    one OpenMP thread, Hydra's short errors unless asked otherwise; ``extra`` on top."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", **extra}


def cc_train_cmd(*args: str) -> list[str]:
    """``python -m cc_torchrl.train <args>``."""
    return [sys.executable, "-m", "cc_torchrl.train", *args]


def run_process(cmd: list[str], *, cwd, env: dict | None = None, timeout: float = 300,
                check: bool = False) -> subprocess.CompletedProcess:
    """``cmd`` in a process of its own, with the environment of :func:`cli_env` and ``env`` on top (a
    value of ``None`` unsets the variable), its output captured; with ``check``, it must exit 0."""
    variables = cli_env(**{k: v for k, v in (env or {}).items() if v is not None})
    for key in [k for k, v in (env or {}).items() if v is None]:
        variables.pop(key, None)
    result = subprocess.run(cmd, cwd=cwd, env=variables, capture_output=True, text=True, timeout=timeout)
    if check:
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def python_m(module: str, *args: str, cwd, env: dict | None = None, timeout: float = 300,
             check: bool = False) -> subprocess.CompletedProcess:
    """``python -m <module> <args>`` in a process of its own (:func:`run_process`)."""
    return run_process([sys.executable, "-m", module, *args], cwd=cwd, env=env, timeout=timeout, check=check)


def alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie, ended and not yet reaped, does not)."""
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


def cc_train_process(*args: str, cwd, env: dict | None = None, timeout: float = 300,
                     check: bool = False) -> subprocess.CompletedProcess:
    """``cc-train <args>`` in a process of its own (``python -m cc_torchrl.train``, :func:`run_process`)."""
    return run_process(cc_train_cmd(*args), cwd=cwd, env=env, timeout=timeout, check=check)


# -- in this process ------------------------------------------------------------------------------


class _FdCapture:
    """What is written to file descriptor ``fd`` (1 or 2), by Python or not, and to ``sys.<name>``."""

    def __init__(self, fd: int, name: str) -> None:
        self.fd, self.name = fd, name
        getattr(sys, name).flush()
        self.tmp = tempfile.TemporaryFile()
        self.saved_fd = os.dup(fd)
        os.dup2(self.tmp.fileno(), fd)
        self.saved_stream = getattr(sys, name)
        self.stream = open(fd, "w", encoding="utf-8", errors="replace", buffering=1, closefd=False)
        setattr(sys, name, self.stream)

    def done(self) -> str:
        self.stream.flush()
        setattr(sys, self.name, self.saved_stream)
        self.stream.close()
        os.dup2(self.saved_fd, self.fd)
        os.close(self.saved_fd)
        self.tmp.seek(0)
        text = self.tmp.read().decode("utf-8", errors="replace")
        self.tmp.close()
        return text


def _loggers() -> dict[str, logging.Logger]:
    loggers = {name: logger for name, logger in logging.Logger.manager.loggerDict.items()
               if isinstance(logger, logging.Logger)}
    return {"": logging.getLogger(), **loggers}


@contextlib.contextmanager
def _logging_kept():
    """Hydra configures logging for each run (``dictConfig``: the console and the run's log file on the
    root logger); afterwards every logger has its level and handlers back, and the run's are closed."""
    before = {name: (lg.level, list(lg.handlers), lg.propagate, lg.disabled) for name, lg in _loggers().items()}
    kept = {id(h) for _, handlers, _, _ in before.values() for h in handlers}
    try:
        yield
    finally:
        for name, lg in _loggers().items():
            for handler in list(lg.handlers):
                if id(handler) not in kept:
                    lg.removeHandler(handler)
                    handler.close()
            if name in before:
                lg.level, handlers, lg.propagate, lg.disabled = before[name]
                lg.handlers[:] = handlers
        logging.Logger.manager._clear_cache()


@contextlib.contextmanager
def _signals_kept():
    """The handlers of the signals a run installs handlers for, put back."""
    kept = {}
    for sig in signal.valid_signals():
        with contextlib.suppress(OSError, ValueError, RuntimeError):
            handler = signal.getsignal(sig)
            if handler is not None:
                kept[sig] = handler
    try:
        yield
    finally:
        for sig, handler in kept.items():
            if signal.getsignal(sig) is not handler:
                signal.signal(sig, handler)


@contextlib.contextmanager
def _random_kept():
    state = torch.get_rng_state(), np.random.get_state(), random.getstate()
    try:
        yield
    finally:
        torch.set_rng_state(state[0])
        np.random.set_state(state[1])
        random.setstate(state[2])


@contextlib.contextmanager
def _process_kept(cwd, argv: list[str], env: dict[str, str]):
    """What a process of its own would not share with this one, put back afterwards."""
    from hydra.core.global_hydra import GlobalHydra

    environ, path, old_argv, old_cwd = dict(os.environ), list(sys.path), list(sys.argv), os.getcwd()
    threads = torch.get_num_threads()
    try:
        with _logging_kept(), _signals_kept(), _random_kept(), warnings.catch_warnings():
            os.environ.update(env)
            torch.set_num_threads(1)  # as OMP_NUM_THREADS=1 gives a process of its own
            os.chdir(cwd)
            sys.argv[:] = argv
            yield
    finally:
        GlobalHydra.instance().clear()
        os.chdir(old_cwd)
        sys.argv[:] = old_argv
        sys.path[:] = path
        os.environ.clear()
        os.environ.update(environ)
        torch.set_num_threads(threads)


def cc_train(*args: str, cwd, env: dict | None = None, check: bool = False,
             script: str | os.PathLike | None = None) -> subprocess.CompletedProcess:
    """``python -m cc_torchrl.train <args>`` in this process (see the module docstring), run from ``cwd``
    with ``HYDRA_FULL_ERROR=0`` and ``OMP_NUM_THREADS=1``, as :func:`cli_env` has them, and ``env`` on top;
    ``script``: ``python <script> <args>`` instead (a file that starts cc-train under
    ``if __name__ == "__main__"``). Returns the ``CompletedProcess`` a process would give; with ``check``, it
    must exit 0."""
    from cc_torchrl import train

    variables = {"OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", **(env or {})}
    argv = [str(script) if script is not None else train.__file__, *map(str, args)]
    code: int = 0
    with _process_kept(cwd, argv, variables):
        out = _FdCapture(1, "stdout")
        try:
            err = _FdCapture(2, "stderr")
        except BaseException:
            out.done()
            raise
        try:
            try:
                if script is None:
                    train.main()
                else:
                    sys.path.insert(0, str(Path(script).resolve().parent))  # as `python <script>` has it
                    runpy.run_path(str(script), run_name="__main__")
            except SystemExit as stop:
                if stop.code is None or isinstance(stop.code, int):
                    code = stop.code or 0
                else:
                    print(stop.code, file=sys.stderr)
                    code = 1
            except Exception:  # noqa: BLE001 - what Python does with an exception nothing caught
                traceback.print_exc(file=sys.stderr)
                code = 1
        finally:
            stdout, stderr = out.done(), err.done()
    result = subprocess.CompletedProcess(argv, code, stdout, stderr)
    if check:
        assert code == 0, stdout[-3000:] + stderr[-3000:]
    return result
