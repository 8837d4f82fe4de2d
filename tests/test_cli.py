"""cc-train as a user types it: a run, a joblib sweep, a bad override, the multi-process collector.

In this process (:func:`tests.cli.cc_train`) but for the joblib sweeps, the collector workers and the
``cc-train`` script, which run in a process of their own."""

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from tests.cli import cc_train, cc_train_cmd, cc_train_process, cli_env, run_process
from tests.conftest import tiny


#: a sweep's tiny jobs: 50 random frames, so that the 100-frame runs also learn (validation refuses runs that cannot)
SWEEP = [o for o in tiny(["collector.total_frames=100", "collector.init_random_frames=50", "eval.episodes=0",
                          "checkpoint.every=0"]) if not o.startswith("loss=")]


def test_cli_run_writes_its_results(tmp_path):
    run_dir = tmp_path / "run"
    cc_train(*tiny(["collector.total_frames=150"]), f"hydra.run.dir={run_dir}", cwd=tmp_path, check=True)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == 150 and summary["loss"] == "sac"
    assert (run_dir / ".hydra" / "config.yaml").exists(), "the resolved config is saved"
    assert (run_dir / "learning_curve.png").exists()


def test_joblib_multirun(tmp_path):
    """Hydra's joblib launcher runs the jobs in two worker processes; a failing job (seed=-1 is not a seed) does not
    stop the sweep, and is reported at its end with the others that failed."""
    sweep = tmp_path / "sweep"
    result = cc_train_process("-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "loss=td3,sac", "seed=0,-1,1",
                              *SWEEP, f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    summaries = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/summary.json"))]
    assert sorted((s["loss"], s["seed"]) for s in summaries) == [("sac", 0), ("sac", 1), ("td3", 0), ("td3", 1)]
    assert json.loads((sweep / "2" / "summary.json").read_text())["frames"] == 100, "the job after the failed one ran"
    assert not (sweep / "1" / "summary.json").exists() and not (sweep / "4" / "summary.json").exists()
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train: ")]
    seed = "seed=-1 is not supported; expected an integer in [0, 2147483647]."
    assert lines[-3:] == [
        f"cc-train: job 1 (loss=td3 seed=-1) failed with exit 2 in {sweep / '1'}: {seed}",
        f"cc-train: job 4 (loss=sac seed=-1) failed with exit 2 in {sweep / '4'}: {seed}",
        "cc-train: error: 2 of 6 sweep jobs failed (job 1, 4); exit 2, the first failed job's.",
    ]


@pytest.mark.parametrize("override", ["optim.lrr=1", "loss=sd4"])
def test_bad_override_fails_without_running(tmp_path, override):
    result = cc_train(override, f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert result.returncode != 0
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize("collector", [
    ["collector=multi_sync", "collector.num_workers=2"],
    ["collector=async", "collector.num_workers=1", "collector.num_envs=2", "collector.vectorization=async"],
], ids=["multi_sync", "async-vector"])
def test_worker_collectors_and_a_clean_console(tmp_path, collector):
    """HalfCheetah in worker processes (two; one that steps two copies in processes of their own): the console
    (not a terminal here) holds plain lines, none of the dependencies' chatter, and ends with the result."""
    run_dir = tmp_path / "run"
    result = cc_train_process(*tiny([*collector, "collector.total_frames=200",
                                     "env=halfcheetah"], "td3"), f"hydra.run.dir={run_dir}", cwd=tmp_path, check=True)
    assert json.loads((run_dir / "summary.json").read_text())["frames"] == 200
    console = result.stdout + result.stderr
    for chatter in ("\x1b[", "[torchrl][INFO]", "settotalmass", "FutureWarning", "Warning:"):
        assert chatter not in console, chatter
    assert "\x1b[" not in (run_dir / "train.log").read_text()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    done = result.stdout.splitlines()[-1].split(" - ", 1)[1]
    assert re.match(r"done: 200 frames in \d+ s \((\w+ \d+%, )+other \d+%\), evaluation return ", done), done
    assert sum(" fps " in line for line in result.stdout.splitlines()) >= 1


def test_the_bar_shows_this_batch_s_evaluation_and_one_rate(monkeypatch):
    import io
    import time

    from cc_torchrl.trainers.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    screen = Terminal()
    monkeypatch.setattr(sys, "stderr", screen)
    progress = Progress(300, 0)
    time.sleep(0.15)  # past tqdm's minimum refresh interval
    progress.update(150, 150, -5.0)
    progress.close()
    last = [frame for frame in screen.getvalue().split("\r") if "150/300" in frame][-1]
    assert "eval -5.0" in last and "fps" not in last and last.count("/s") == 1


# -- Hydra's conventions: compose-time errors, schemas, sweeps, presets, local environments -------

COMPOSE_ERRORS = [
    ("optim.lr=fast", "optim.lr='fast' is not supported; expected a number (Value 'fast' of type 'str' could not be "
                      "converted to Float)."),
    ("loss.gamma_=0.9", "loss.gamma_ is not a key of loss (SACLossConfig); expected one of {sac_keys} "
                        "(did you mean loss.gamma?)."),
    ("env=pendulm", "env='pendulm' is not an option of env; expected one of ant, halfcheetah, hopper, humanoid, "
                    "inverted_pendulum, pendulum, pusher, reacher, walker2d (did you mean pendulum?)."),
    ("env=base_env", "env='base_env' is not an option of env; expected one of ant, halfcheetah, hopper, humanoid, "
                     "inverted_pendulum, pendulum, pusher, reacher, walker2d."),
    ("seed=[1", "the override 'seed=[1' cannot be parsed (no viable alternative at input '[1'); expected key=value, "
                "group=option, +key=value or ~key (a value with spaces or brackets in quotes)."),
]


@pytest.mark.parametrize("override, message", COMPOSE_ERRORS, ids=[c[0] for c in COMPOSE_ERRORS])
def test_compose_errors_are_one_line(override, message):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from cc_torchrl.compose_errors import compose_error
    from tests.conftest import compose_config

    with pytest.raises(Exception) as caught:  # noqa: B017 - whatever Hydra raises, cc-train words it
        if override.startswith("seed=["):
            OverridesParser.create().parse_overrides([override])
        compose_config([override])
    sac_keys = ", ".join(f.name for f in dataclasses.fields(OmegaConf.get_type(compose_config([]).loss)))
    assert compose_error(caught.value) == message.format(sac_keys=sac_keys)


def test_a_compose_error_exits_2_in_one_line(tmp_path):
    run = tmp_path / "run"
    result = cc_train("optim.lr=fast", f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == ["cc-train: error: " + COMPOSE_ERRORS[0][1]]
    assert not run.exists(), "nothing is written"
    full = cc_train("env=pendulm", f"hydra.run.dir={run}", cwd=tmp_path, env={"HYDRA_FULL_ERROR": "1"})
    assert full.returncode == 1 and "Traceback (most recent call last)" in full.stderr
    assert "Could not find 'env/pendulm'" in full.stderr


def test_schemas_are_not_options(tmp_path):
    from hydra.core.config_store import ConfigStore

    repo = ConfigStore.instance().repo
    groups = [g for g in repo if g not in ("schema", "hydra") and isinstance(repo[g], dict)]
    assert not [g for g in groups for name in repo[g] if name.startswith("base_")]
    text = cc_train("--help", cwd=tmp_path, check=True).stdout
    groups = [line.split(":")[0] for line in text.split("== Config ==")[0].splitlines() if ": " in line]
    assert {"env", "loss", "experiment"} <= set(groups) and not [g for g in groups if g.startswith(("schema", "hydra"))]


def test_help_says_the_exit_statuses_and_what_a_resume_may_change_from_their_definitions(tmp_path):
    from cc_torchrl.configs.resume_keys import RESUME_FREE
    from cc_torchrl.exits import EXIT_STATUSES

    text = " ".join(cc_train("--help", cwd=tmp_path, check=True).stdout.split())
    for status, meaning in EXIT_STATUSES.items():
        assert f"{status} {meaning}" in text, status
    said = text.split("With resume=true, only ")[1].split("; every other key is the checkpoint's.")[0]
    for key in RESUME_FREE:
        if key == "resume":
            continue
        shown = "the learning rates" if key.endswith("lr") else "the budget" if key == "env.default_frames" else key
        assert shown in said, key
    assert "optim.batch_size" not in said and "loss" not in said


def test_help_into_a_pipe_its_reader_closed_ends_quietly(tmp_path):
    """``cc-train --help | head``: the reader stops reading (here, before the first line), and cc-train exits 0
    with nothing on stderr (before, a BrokenPipeError's traceback and status 1). Its own process: no torch."""
    read, write = os.pipe()
    os.close(read)
    try:
        result = subprocess.run(cc_train_cmd("--help"), cwd=tmp_path, env=cli_env(), stdout=write,
                                stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write)
    assert result.returncode == 0 and result.stderr == "", result.stderr[-2000:]


def test_a_failing_job_does_not_stop_the_sweep(tmp_path):
    """The basic launcher, which runs the jobs in this process (joblib's: :func:`test_joblib_multirun`)."""
    sweep = tmp_path / "sweep"
    result = cc_train("-m", "hydra/launcher=basic", "loss=td3", "optim.lr=-1,1e-3", *SWEEP, f"hydra.sweep.dir={sweep}",
                      cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    assert json.loads((sweep / "1" / "summary.json").read_text())["frames"] == 100, "the job after the failed one ran"
    assert not (sweep / "0" / "summary.json").exists()
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train: ")]
    assert lines[-2:] == [
        f"cc-train: job 0 (optim.lr=-1) failed with exit 2 in {sweep / '0'}: optim.lr=-1.0 is not supported; "
        "expected a number > 0.",
        "cc-train: error: 1 of 2 sweep jobs failed (job 0); exit 2, the first failed job's.",
    ]


def test_a_failing_job_is_reported_in_the_default_timestamped_sweep_dir(tmp_path):
    """``multirun/${now:...}``: the jobs end seconds after the sweep starts, and their records must still be
    found where the sweep began (the directory is not resolved again at each job's end)."""
    result = cc_train("-m", "loss=td3", "optim.lr=1e-3,-1", *SWEEP, cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith("cc-train: ")]
    assert lines[-1] == "cc-train: error: 1 of 2 sweep jobs failed (job 1); exit 2, the first failed job's."
    (sweep,) = (tmp_path / "multirun").glob("*/*")
    assert sorted(p.name for p in (sweep / ".jobs").iterdir()) == ["0.json", "1.json"]


@pytest.mark.parametrize("experiment", ["td3_paper", "sac_paper", "sd3_paper"])
def test_presets_fit_their_warm_up_to_the_budget(experiment):
    from cc_torchrl.configs import validate
    from tests.conftest import compose_config

    default = compose_config([f"experiment={experiment}"])  # Pendulum's 8,000 frames
    assert default.collector.init_random_frames == 800
    validate(default)
    small = compose_config([f"experiment={experiment}", "collector.total_frames=2000"])
    assert small.collector.init_random_frames == 200
    validate(small)
    assert compose_config([f"experiment={experiment}", "env=hopper"]).collector.init_random_frames == 10_000
    chosen = compose_config([f"experiment={experiment}", "collector.init_random_frames=50"])
    assert chosen.collector.init_random_frames == 50


MYMOD = '''
import gymnasium as gym

gym.register("MyEnv-v0", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv", max_episode_steps=50)
'''


def test_a_local_environment_module_with_the_cc_train_script(tmp_path):
    """The console script itself, without this checkout on its path: the module is found in the current directory."""
    (tmp_path / "mymod.py").write_text(MYMOD)
    script = Path(sys.executable).with_name("cc-train")
    run = tmp_path / "run"
    result = run_process([str(script), *tiny(["collector.total_frames=150", "eval.episodes=0", "checkpoint.every=0"],
                                              "td3"), "env.name=mymod:MyEnv-v0", f"hydra.run.dir={run}"],
                         cwd=tmp_path, env={"PYTHONPATH": None})
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((run / "summary.json").read_text())["env"] == "mymod:MyEnv-v0"


def test_each_cc_train_command_keeps_its_records_on_its_own_invocation(monkeypatch):
    """main() makes one Invocation current while it runs (the callbacks and the task function read it) and
    leaves none behind: a second command in the same process starts from empty resume and sweep records."""
    from cc_torchrl import hydra_app, train
    from cc_torchrl.run_records import Invocation

    seen = []

    def task():
        invocation = Invocation.current()
        assert invocation.previous == {} and invocation.sweep_jobs is None, "an earlier command's records"
        invocation.previous["config.yaml"], invocation.sweep_jobs = "seed: 0\n", Path("nowhere")
        seen.append(invocation)

    monkeypatch.setattr(hydra_app, "train_task", task)
    monkeypatch.setattr(sys, "argv", ["cc-train"])
    monkeypatch.setenv("CC_TRAIN_FULL_ERROR", "0")  # main() sets it for the processes it starts
    train.main()
    train.main()
    assert len(seen) == 2 and seen[0] is not seen[1]
    assert Invocation._current is None
