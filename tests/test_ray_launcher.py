"""Sweeps through Hydra's Ray launcher (``pip install ".[ray-sweep]"``): each job runs in a Ray task and
leaves its run directory, cc-report reads the sweep, and a failed job is reported at the end as with
the other launchers. Skipped where the plugin is not installed (it is in no other extra: it needs
cloudpickle < 3)."""

import json

import pytest

from tests.cli import python_m
from tests.conftest import tiny

pytest.importorskip("hydra_plugins.hydra_ray_launcher")

#: a local Ray instance of two CPUs (one per job, Ray's default for a task), without the dashboard
RAY = ["hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2", "+hydra.launcher.ray.init.include_dashboard=false"]


def run(module, *args, cwd):
    """Ray's workers are processes of their own, whatever starts the sweep: the sweep too."""
    return python_m(module, *args, cwd=cwd)


def test_a_sweep_on_ray_writes_every_run_and_cc_report_reads_it(tmp_path):
    sweep = tmp_path / "sweep"
    overrides = [o for o in tiny(["checkpoint.every=0"]) if not o.startswith("loss=")]
    result = run("cc_torchrl.train", "-m", *RAY, "loss=td3,sac", "seed=0", *overrides, f"hydra.sweep.dir={sweep}",
                 cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in result.stdout + result.stderr
    summaries = {p.parent.name: json.loads(p.read_text()) for p in sweep.glob("*/summary.json")}
    assert sorted(summaries) == ["0", "1"]
    assert [(summaries[n]["loss"], summaries[n]["frames"]) for n in ("0", "1")] == [("td3", 300), ("sac", 300)]
    records = [json.loads((sweep / ".jobs" / f"{n}.json").read_text()) for n in (0, 1)]
    assert [(r["code"], r["dir"]) for r in records] == [(0, str(sweep / "0")), (0, str(sweep / "1"))]

    report = run("cc_torchrl.report", str(sweep), cwd=tmp_path)
    assert report.returncode == 0, report.stdout + report.stderr
    text = (sweep / "report.md").read_text()
    assert "2 runs in 2 groups" in text and "| td3 |" in text and "| sac |" in text


def test_a_failed_job_on_ray_is_reported_and_sets_the_exit_status(tmp_path):
    sweep = tmp_path / "sweep"
    overrides = tiny(["checkpoint.every=0", "env.name=Pendulum-v1,Nope-v1"], loss="td3")
    result = run("cc_torchrl.train", "-m", *RAY, *overrides, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert result.returncode == 2, result.stdout[-3000:] + result.stderr[-3000:]
    assert (sweep / "0" / "summary.json").is_file(), "the other job ran to its end"
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train:")]
    assert lines[0].startswith(f"cc-train: job 1 (env.name=Nope-v1) failed with exit 2 in {sweep / '1'}: "
                               "env.name='Nope-v1' is not a registered gymnasium environment")
    assert lines[-1] == "cc-train: error: 1 of 2 sweep jobs failed (job 1); exit 2, the first failed job's."
