"""cc-train as a user types it: a run, a joblib sweep, a bad override, the multi-process collector."""

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import tiny


def cc_train(*args, cwd, check=True):
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    cmd = [sys.executable, "-m", "cc_torchrl.train", *args]
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    if check:
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def test_cli_run_writes_its_results(tmp_path):
    run_dir = tmp_path / "run"
    cc_train(*tiny(["collector.total_frames=150"]), f"hydra.run.dir={run_dir}", cwd=tmp_path)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == 150 and summary["loss"] == "sac"
    assert (run_dir / ".hydra" / "config.yaml").exists(), "the resolved config is saved"
    assert (run_dir / "learning_curve.png").exists()


def test_joblib_multirun(tmp_path):
    sweep = tmp_path / "sweep"
    # 50 random frames, so that the 100-frame runs also learn (validation refuses runs that cannot)
    overrides = [o for o in tiny(["collector.total_frames=100", "collector.init_random_frames=50", "eval.episodes=0",
                                  "checkpoint.every=0"]) if not o.startswith("loss=")]
    cc_train("-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "loss=td3,sac", "seed=0,1",
             *overrides, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    summaries = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/summary.json"))]
    assert sorted((s["loss"], s["seed"]) for s in summaries) == [("sac", 0), ("sac", 1), ("td3", 0), ("td3", 1)]


@pytest.mark.parametrize("override", ["optim.lrr=1", "loss=sd4"])
def test_bad_override_fails_without_running(tmp_path, override):
    result = cc_train(override, f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path, check=False)
    assert result.returncode != 0
    assert not (tmp_path / "run" / "summary.json").exists()


def test_multi_sync_collector(tmp_path):
    run_dir = tmp_path / "run"
    cc_train(*tiny(["collector=multi_sync", "collector.num_workers=2", "collector.total_frames=200"], "td3"),
             f"hydra.run.dir={run_dir}", cwd=tmp_path)
    assert json.loads((run_dir / "summary.json").read_text())["frames"] == 200
