"""A three-trial Optuna study at tiny size: failed trials listed like the other launchers', a non-zero exit."""

import json
import re

import pytest

from tests.cli import cc_train_process
from tests.conftest import tiny

pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="the optuna extra (pip install '.[optuna]')")

TRIAL = [o for o in tiny(["collector.total_frames=100", "collector.init_random_frames=50", "eval.every=100",
                          "checkpoint.every=0"]) if not o.startswith("loss=")]


def test_an_optuna_study_lists_its_failed_trials_and_exits_non_zero(tmp_path):
    sweep = tmp_path / "study"
    # a process of its own: the plugin's imports (Optuna's, alembic's) are part of what its console shows
    result = cc_train_process("-m", "hydra/sweeper=optuna", "hydra.sweeper.n_trials=3",
                              "hydra.sweeper.direction=maximize", "hydra.sweeper.max_failure_rate=1.0",
                              "hydra.sweeper.sampler.seed=1", "loss=td3", "loss.gamma=choice(0.9,1.5)", *TRIAL,
                              f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    finished = sorted(p.parent.name for p in sweep.glob("*/summary.json"))
    failed = sorted(p.name for p in sweep.iterdir() if p.name.isdigit() and p.name not in finished)
    assert finished and failed, (finished, failed)  # the seeded sampler draws both values
    assert len(finished) + len(failed) == 3, "every trial ran: max_failure_rate=1.0 lets the study go on"
    for num in finished:
        assert json.loads((sweep / num / "summary.json").read_text())["frames"] == 100
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train: ")]
    listed = [line for line in lines if line.startswith("cc-train: job ")]
    assert listed == [
        f"cc-train: job {num} (loss.gamma=1.5) failed with exit 2 in {sweep / num}: loss.gamma=1.5 is not "
        "supported; expected a number in [0, 1)." for num in failed
    ]
    assert lines[-1] == (f"cc-train: error: {len(failed)} of 3 sweep jobs failed (job {', '.join(failed)}); exit 2, "
                         "the first failed job's.")
    assert not re.search(r"setup plugin", result.stdout + result.stderr), "an optional plugin's set-up noise"
