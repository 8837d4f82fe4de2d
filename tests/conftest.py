import os

# one intra-op thread in every process the suite starts (its workers, the collectors' workers, cc-train):
# the suite runs in a process per core, and OpenMP threads that spin beside another busy process slow both
os.environ.setdefault("OMP_NUM_THREADS", "1")
# what cc-train's main() sets before Ray is imported, for the runs in this process (Ray reads it as it is imported):
# otherwise Ray's C++ core takes SIGTERM over as Ray starts, and a SIGTERM then crashes the process
os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")

import subprocess  # noqa: E402 (after the thread count, which torch reads when imported)
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module

from cc_torchrl.configs import register_configs

register_configs()

#: Overrides that shrink any run to a smoke test: a few hundred frames, tiny networks.
TINY = [
    "collector.total_frames=300",
    "collector.frames_per_batch=50",
    "collector.init_random_frames=100",
    "optim.batch_size=32",
    "network.hidden_sizes=[32,32]",
    "eval.every=150",
    "eval.episodes=1",
    "env.max_episode_steps=50",
    "checkpoint.every=150",
    "logger.every=100",
    "replay.size=1000",
    "loss.num_samples=8",
]


def compose_config(overrides=()):
    """Compose ``conf/config.yaml`` with ``overrides`` exactly as cc-train would."""
    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        return compose("config", overrides=list(overrides))


def tiny(overrides=(), loss="sac"):
    """A tiny run's overrides; ``loss.num_samples`` only where the loss has it."""
    keys = [o for o in TINY if loss == "sd3" or not o.startswith("loss.num_samples")]
    return [f"loss={loss}", *keys, *overrides]


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny networks gain nothing from intra-op threads, and on a busy 2-core machine OpenMP's
    spinning threads make them many times slower (the subprocesses get OMP_NUM_THREADS=1)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


REPO = Path(__file__).resolve().parents[1]


def run_benchmark(module: str, *args: str) -> None:
    """Run ``python -m benchmarks.<module> <args>`` from the repository root; it must exit 0."""
    cmd = [sys.executable, "-m", f"benchmarks.{module}", *args]
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
