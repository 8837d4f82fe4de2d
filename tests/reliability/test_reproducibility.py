"""The same seed gives the same metrics on the CPU, with either replay buffer; the seeds are in summary.json."""

import json

import numpy as np
import pytest

from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny

#: what legitimately differs between two runs of one config: time (frames/s, each step's share of a
#: report window, the summary's wall time and seconds per step)
TIMING_LOGS = ("train/fps", "time/")
TIMING_SUMMARY = {"wall_time_s", "fps", "segments", "phase_seconds"}


def metrics(run_dir):
    scalars = run_dir / "logs" / "scalars"
    logs = {str(p.relative_to(scalars).with_suffix("")): p.read_text() for p in scalars.rglob("*.csv")}
    summary = json.loads((run_dir / "summary.json").read_text())
    return ({k: v for k, v in logs.items() if not k.startswith(TIMING_LOGS)},
            {k: v for k, v in summary.items() if k not in TIMING_SUMMARY})


@pytest.mark.parametrize("replay", ["uniform", "prioritized"])
def test_the_same_seed_gives_the_same_metrics(tmp_path, replay):
    overrides = ["collector.total_frames=200", "eval.every=100", "logger.every=50", "checkpoint.every=0",
                 f"replay={replay}"]
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        # numpy's global generator in another state before each run: the run must not draw from it
        # (TorchRL's CPU prioritized sampler does, unless it is given a generator of its own)
        np.random.seed(len(name) * seed * 7919 + ord(name))
        train(compose_config(tiny([*overrides, f"seed={seed}"], "sac")), tmp_path / name)
    (logs_a, summary_a), (logs_b, summary_b), (logs_c, summary_c) = (metrics(tmp_path / n) for n in "abc")
    assert {"train/loss_qvalue", "train/loss_actor", "train/alpha", "eval/return_mean"} <= set(logs_a)
    assert logs_a == logs_b and summary_a == summary_b
    assert summary_a["seed"] == 3
    assert summary_a["seeds"] == {"torch": 3, "env": 3, "eval_env": 10_003, "collector": 3, "replay": 3}
    # and the comparison can fail: another seed moves every learned number
    assert logs_c["train/loss_qvalue"] != logs_a["train/loss_qvalue"]
    assert summary_c["eval_return_mean"] != summary_a["eval_return_mean"]
