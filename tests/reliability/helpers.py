"""Helpers of the reliability tests: running ``cc-train`` as a user would, in a subprocess."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def cli_env(**extra):
    """The environment of a ``cc-train`` subprocess: this checkout importable (for the test
    environments), one OpenMP thread, Hydra's short errors unless asked otherwise."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", **extra}


def cc_train_cmd(*args):
    return [sys.executable, "-m", "cc_torchrl.train", *args]


def run_cc_train(*args, cwd, timeout=120, **env):
    return subprocess.run(cc_train_cmd(*args), cwd=cwd, env=cli_env(**env), capture_output=True, text=True,
                          timeout=timeout)
