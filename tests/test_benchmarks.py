"""The benchmarks run (on toy sizes), write their tables and give their baselines the options they take.

Every script of ``benchmarks/`` answers ``--help`` and has a smoke test that runs its ``main`` on the tiniest sizes it
takes, so that an import or argument error fails here and not on the machine the benchmark is meant for (the GPU
check above all: its device time is minutes).
"""

import doctest
import importlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from benchmarks import gpu_check, gpu_throughput

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.stem for p in (REPO / "benchmarks").glob("*.py") if not p.name.startswith("_"))
#: a run tiny enough for the CPU: 100 random frames, then two logged rows of 100 frames, 32-32 networks
TINY_RUN = ["--device", "cpu", "--log-every", "100", "--hidden", "32", "32", "--batch-size", "32"]


def table_rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("| ") and "---" not in line]


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_benchmark_answers_help(name, capsys):
    module = importlib.import_module(f"benchmarks.{name}")
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith("usage: ")


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_benchmark_has_a_smoke_test(name):
    """A test somewhere under tests/ named for the script (``test_<name>_...``) or running it."""
    marks = (f"def test_{name}_", f'run_benchmark("{name}"', f"{name}.main(")
    assert any(mark in path.read_text() for path in (REPO / "tests").rglob("test_*.py") for mark in marks), (
        f"benchmarks/{name}.py has no smoke test: no test under tests/ is named test_{name}_... or runs it")


@pytest.mark.parametrize("name", [n for n in SCRIPTS if ">>> " in (REPO / "benchmarks" / f"{n}.py").read_text()])
def test_the_benchmarks_examples_hold(name):
    result = doctest.testmod(importlib.import_module(f"benchmarks.{name}"), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_update_throughput_runs_every_contender_and_writes_its_table(tmp_path):
    from benchmarks import update_throughput

    out = tmp_path / "update_throughput.md"
    update_throughput.main(["--rounds", "1", "--seconds", "0.05", "--hidden", "8", "8", "--batch-size", "8",
                            "--sd3-hidden", "8", "8", "--sd3-batch-size", "4", "--plain", "--markdown", str(out)])
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ") and "---" not in line]
    assert [row.split(" | ")[:2] for row in rows] == [["| loss", "modules"]] + [
        [f"| {name}", shape] for shape in ("builders", "user") for name in ("DDPG", "TD3", "SAC", "SD3")]
    assert "plain PyTorch updates/s" in rows[0] and "cc_torchrl generic updates/s" in rows[0]
    assert "cc_torchrl unblocked updates/s" in rows[0]
    assert out.read_text().startswith("Command: `python -m benchmarks.update_throughput --rounds 1")


def test_the_learning_benchmark_gives_sb3_only_the_overrides_it_can_express():
    from benchmarks.learning import sb3_options

    assert sb3_options(["loss.n_step=3"]) == ["--n-step=3"]
    assert sb3_options([]) == []
    with pytest.raises(ValueError, match=r"override 'replay.size=25000' has no Stable-Baselines3 counterpart"):
        sb3_options(["loss.n_step=3", "replay.size=25000"])


def test_learning_runs_a_tiny_budget_and_writes_its_table_and_figure(tmp_path):
    from benchmarks import learning

    learning.main(["--losses", "td3", "--envs", "Pendulum-v1", "--frames", "200", "--eval-every", "100",
                   "--episodes", "1", "--out", str(tmp_path), "--", "collector.frames_per_batch=50",
                   "collector.init_random_frames=50", "optim.batch_size=16", "network.hidden_sizes=[16,16]",
                   "env.max_episode_steps=50", "logger.every=50", "replay.size=500"])
    [run] = json.loads((tmp_path / "learning.json").read_text())
    assert (run["env"], run["loss"], run["frames"]) == ("Pendulum-v1", "td3", 200)
    assert [frame for frame, _ in run["curve"]] == [100, 200]
    assert [row[:4] for row in table_rows((tmp_path / "learning.md").read_text())[1:]] == [
        ["Pendulum-v1", "td3", "–", "1"]]
    assert (tmp_path / "learning.png").stat().st_size > 0


# SB3 advises a Monitor around the evaluation environment; the baseline sums the returns of a plain one, as cc-train
@pytest.mark.filterwarnings("ignore:Evaluation environment is not wrapped with a ``Monitor``:UserWarning")
def test_sb3_baseline_runs_and_writes_a_run_s_summary_and_curve(tmp_path):
    pytest.importorskip("stable_baselines3")
    from benchmarks import sb3_baseline

    sb3_baseline.main(["--algo", "td3", "--env", "Pendulum-v1", "--frames", "200", "--eval-every", "100",
                       "--episodes", "1", "--out", str(tmp_path)])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (summary["loss"], summary["frames"], summary["n_step"]) == ("td3", 200, 1)
    curve = (tmp_path / "logs" / "scalars" / "eval" / "return_mean.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in curve] == ["100", "200"]


def test_the_sb3_baseline_with_n_step_uses_sb3s_n_step_buffer():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer

    from benchmarks.sb3_baseline import build

    plain, nstep = build("td3", "Pendulum-v1", 0, 1000), build("td3", "Pendulum-v1", 0, 1000, n_step=3)
    assert type(plain.replay_buffer) is ReplayBuffer
    assert isinstance(nstep.replay_buffer, NStepReplayBuffer)
    assert (nstep.replay_buffer.n_steps, nstep.replay_buffer.gamma) == (3, 0.99)


def test_end_to_end_runs_both_contenders_and_writes_its_table(tmp_path):
    pytest.importorskip("stable_baselines3")
    from benchmarks import end_to_end

    out, data = tmp_path / "end_to_end.md", tmp_path / "end_to_end.json"
    end_to_end.main(["--algos", "td3", "--settings", "one", "--frames", "500", "--warmup", "300", "--log-every",
                     "100", "--rounds", "1", "--update-seconds", "0.1", "--update-frames", "300", "--json", str(data),
                     "--markdown", str(out)])
    [row] = json.loads(data.read_text())
    assert (row["algo"], row["setting"]) == ("td3", "one")
    assert all(row[key] > 0 for key in ("cc_fps", "sb3_fps", "learning_fps", "sb3_learning_fps", "update_only"))
    assert [r[:2] for r in table_rows(out.read_text())[1:]] == [["TD3", "one"]]


def test_the_end_to_end_benchmark_reads_the_learning_phase_from_the_run_s_log(tmp_path):
    """Frames/s between the first row past the warm-up and the last; the update share over the windows
    in between, not the one that ends at the first row."""
    from benchmarks.end_to_end import learning_phase

    write_log(tmp_path)
    fps, share = learning_phase(tmp_path, warmup=1000)
    assert fps == pytest.approx(1000 / 5.0) and share == pytest.approx(0.85)
    with pytest.raises(ValueError, match="logged 1 train/fps row"):
        learning_phase(tmp_path, warmup=2000)


def write_log(run_dir: Path) -> None:
    """The ``train/fps`` and ``time/update_share`` rows of a run: 1000 frames at 10 s, 1500 at 15 s, 2000 at
    17.5 s, 2500 at 20 s (cumulative frames/s since the start)."""
    scalars = run_dir / "logs" / "scalars"
    (scalars / "train").mkdir(parents=True)
    (scalars / "time").mkdir()
    (scalars / "train" / "fps.csv").write_text("1000,100\n1500,100\n2000,114.28571428571429\n2500,125\n")
    (scalars / "time" / "update_share.csv").write_text("1000,0.1\n1500,0.5\n2000,0.8\n2500,0.9\n")


def test_replay_memory_fills_each_buffer_and_measures_checkpoints(tmp_path):
    from benchmarks import replay_memory

    replay_memory.main(["--size", "1500", "--json", str(tmp_path / "memory.json")])
    rows = json.loads((tmp_path / "memory.json").read_text())
    assert [(r["kind"], r["transitions"]) for r in rows] == [("uniform", 1500), ("prioritized", 1500)]
    assert all(r["storage_MB"] >= r["raw_MB"] > 0 for r in rows)
    replay_memory.main(["--checkpoint", "--size", "1000", "--short", "100", "--long", "1000", "--json",
                        str(tmp_path / "checkpoint.json")])
    rows = json.loads((tmp_path / "checkpoint.json").read_text())
    assert [(r["run"], r["kind"]) for r in rows] == [
        (run, kind) for run in ("short", "long") for kind in ("uniform", "prioritized")]
    # a checkpoint holds the transitions, TorchRL's dumps the whole capacity
    assert all(r["checkpoint_MB"] < r["dumps_MB"] for r in rows if r["run"] == "short")
    with pytest.raises(SystemExit, match="2"):
        replay_memory.main(["--size", "0"])


def test_loss_parity_prints_every_loss_against_both_references(tmp_path):
    from benchmarks import loss_parity

    out, data = tmp_path / "loss_parity.md", tmp_path / "loss_parity.json"
    loss_parity.main(["--seeds", "1", "--json", str(data), "--markdown", str(out)])
    results = json.loads(data.read_text())
    assert list(results["reference"]) == ["DDPG", "TD3", "SAC", "SD3", "SD3 (importance sampling)"]
    assert list(results["torchrl"]) == ["DDPG", "TD3", "SAC"]
    assert all(0 <= d < 1e-4 for rows in results.values() for worst in rows.values() for d in worst.values())
    assert out.read_text().startswith("Command: `python -m benchmarks.loss_parity --seeds 1")


# -- the GPU throughput and the GPU check, in their CPU mode ------------------------------------------------------


def test_gpu_throughput_runs_on_the_cpu_and_writes_its_table(tmp_path):
    out, data = tmp_path / "gpu_throughput.md", tmp_path / "gpu_throughput.json"
    gpu_throughput.main([*TINY_RUN, "--algos", "sac", "--modes", "eager", "--frames", "300", "--warmup", "100",
                         "--json", str(data), "--markdown", str(out)])
    [row] = json.loads(data.read_text())
    assert (row["algo"], row["mode"], row["status"], row["published_h100"]) == ("sac", "eager", "done", 127)
    assert row["fps"] > 0 and row["learning_fps"] > 0 and 0 < row["update_share"] <= 1
    text = out.read_text()
    assert text.startswith("Command: `python -m benchmarks.gpu_throughput --device cpu")
    assert "a check of the script, not a measurement; device: CPU" in text
    [header, cells] = table_rows(text)
    assert cells[:4] == ["SAC", "eager", "300 (100 warm-up)", f"done in {row['wall_s']:.0f} s"]
    assert cells[-2:] == ["127", "–"]  # the published figure, but no ratio to a CPU check's


def test_gpu_throughput_refuses_bad_input_in_one_line(capsys):
    for argv, message in [
        (["--device", "tpu"], "--device='tpu' is not a device this benchmark runs on; expected cuda, cuda:N or cpu"),
        (["--device", "cpu", "--frames", "1200", "--warmup", "300"],
         "--frames=1200 leaves fewer than two logged rows after --warmup=300 (a row every --log-every=500 frames); "
         "expected --frames >= 1300"),
        (["--device", "cpu", "--warmup", "100"], "--warmup=100 is shorter than a batch (--batch-size=256); the updates "
         "start only once the replay holds one: expected --warmup >= 256"),
        (["--device", "cpu", "--frames", "0"], "argument --frames: '0' is not a whole number >= 1"),
    ]:
        with pytest.raises(SystemExit, match="2"):
            gpu_throughput.main(argv)
        assert capsys.readouterr().err.splitlines()[-1] == f"python -m benchmarks.gpu_throughput: error: {message}"


def test_a_refused_cc_train_override_fails_before_any_run():
    good = gpu_throughput.command("td3", "cpu", "compile+cudagraphs", 2000, 1000, Path("run"))
    gpu_throughput.check_commands([good])
    with pytest.raises(ValueError, match=r"^cc-train refuses loss=td3 .* optim\.batch_size=0 .*: optim\.batch_size=0 "
                                         r"is not supported; expected an integer >= 1\.$"):
        gpu_throughput.check_commands([gpu_throughput.command("td3", "cpu", "eager", 2000, 1000, Path("run"),
                                                              batch_size=0)])
    with pytest.raises(ValueError, match=r"^cc-train refuses loss=td3 .* optim\.nonsense=1: Could not override "
                                         r"'optim\.nonsense'\.$"):
        gpu_throughput.check_commands([[*good, "optim.nonsense=1"]])


def test_a_stopped_run_keeps_the_figure_of_the_rows_it_logged(tmp_path, monkeypatch):
    write_log(tmp_path)
    monkeypatch.setattr(gpu_throughput, "run_bounded", lambda cmd, timeout_s: (31.0, None, ""))
    row = gpu_throughput.measure("td3", "eager", "cpu", 20_000, 1000, tmp_path, timeout_s=30)
    assert (row["status"], row["fps"], row["learning_fps"]) == ("timed out", None, pytest.approx(200.0))
    assert row["detail"] == "timed out after 30 s (learning-phase figure from the rows it logged)"
    monkeypatch.setattr(gpu_throughput, "run_bounded", lambda cmd, timeout_s: (3.0, None, ""))
    row = gpu_throughput.measure("td3", "eager", "cpu", 20_000, 1000, tmp_path / "empty", timeout_s=3)
    assert row["learning_fps"] is None
    assert row["detail"] == "timed out after 3 s; no learning-phase figure ([Errno 2] No such file or directory: " \
                            "'empty/logs/scalars/train/fps.csv')"
    monkeypatch.setattr(gpu_throughput, "run_bounded",
                        lambda cmd, timeout_s: (3.0, 2, "some log line\ncc-train: error: the reason\n"))
    row = gpu_throughput.measure("td3", "eager", "cpu", 20_000, 1000, tmp_path, timeout_s=3)
    assert (row["status"], row["learning_fps"]) == ("failed", None)
    assert row["detail"] == "cc-train exited 2: cc-train: error: the reason"


def test_a_run_past_its_time_is_stopped_with_what_it_started(tmp_path):
    """The run's process group is ended: a process it started does not outlive it."""
    pid_file = tmp_path / "pid"
    code = ("import subprocess, sys, time; "
            "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
            f"open({str(pid_file)!r}, 'w').write(str(p.pid)); time.sleep(60)")
    start = time.perf_counter()
    wall, status, _ = gpu_throughput.run_bounded([sys.executable, "-c", code], timeout_s=3)
    assert status is None and 3 <= wall < 20 and time.perf_counter() - start < 20
    child = int(pid_file.read_text())
    stat = Path(f"/proc/{child}/stat")
    for _ in range(50):  # the orphan is reaped by init shortly after it is killed
        if not stat.exists() or stat.read_text().split(") ")[1].startswith("Z"):
            break
        time.sleep(0.1)
    else:
        os.kill(child, 9)
        pytest.fail(f"process {child}, started by the stopped run, is still running")


def test_gpu_check_runs_every_step_on_the_cpu_and_leaves_the_results_folder_alone(tmp_path, monkeypatch, capsys):
    recorded = gpu_check.RESULTS / "gpu_throughput.md"
    before = recorded.stat().st_mtime_ns if recorded.exists() else None
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gpu_check.main([*TINY_RUN, "--algos", "td3", "--modes", "eager", "--commit", "abc123"])
    [out] = tmp_path.glob("gpu_check_*")
    assert (recorded.stat().st_mtime_ns if recorded.exists() else None) == before
    record = json.loads((out / "gpu_throughput.json").read_text())
    assert [(s["step"].split(" (")[0], s["status"]) for s in record["steps"]] == [
        ("device facts", "passed"), ("CUDA graph tests", "passed"), ("throughput", "passed")]
    assert "skipped" in record["steps"][1]["detail"]  # the on_cuda tests, selected and skipped without CUDA
    [row] = record["rows"]
    assert (row["algo"], row["mode"], row["frames"], row["status"]) == ("td3", "eager", 500, "done")
    assert row["learning_fps"] > 0
    text = (out / "gpu_throughput.md").read_text()
    assert text.startswith("Command: `python -m benchmarks.gpu_check --device cpu")
    assert "\n\nDevice: CPU; torch " in text and "Commit: abc123." in text
    assert table_rows(text)[1][:3] == ["TD3", "eager", "500 (300 warm-up)"]
    printed = capsys.readouterr().out
    assert f"done; results in {out / 'gpu_throughput.md'}" in printed


def test_gpu_check_on_a_device_gives_each_step_its_time_and_writes_what_it_has(tmp_path, monkeypatch, capsys):
    """On CUDA (faked here): the results go to benchmarks/results/; a step past its limit is recorded as timed out
    and the next one runs; a run the budget leaves too little time for is skipped; the exit status says so."""
    monkeypatch.setattr(gpu_check, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(gpu_throughput, "cuda_problem", lambda device: None)
    checked = []
    monkeypatch.setattr(gpu_throughput, "check_commands", checked.extend)
    limits = []

    def timed_out(cmd, timeout_s):
        limits.append(timeout_s)
        return timeout_s, None, "partial output"
    monkeypatch.setattr(gpu_check, "bounded", timed_out)
    runs = []

    def measure(algo, mode, device, frames, warmup, run_dir, timeout_s, **sizes):
        runs.append((algo, mode, frames, round(timeout_s)))
        figure = 700.0 if algo == "td3" else None
        return {"algo": algo, "mode": mode, "frames": frames, "warmup": warmup, "wall_s": 1.0, "fps": figure,
                "learning_fps": figure, "update_share": 0.9, "published_h100": gpu_throughput.published(algo, mode),
                "status": "done" if figure else "failed", "detail": "done in 1 s" if figure else "cc-train exited 1: x"}
    monkeypatch.setattr(gpu_throughput, "measure", measure)
    with pytest.raises(SystemExit, match="1"):
        gpu_check.main(["--budget-s", "75", "--modes", "eager", "compile+cudagraphs", "--commit", "abc123"])
    assert len(checked) == 4 and all("device=cuda" in cmd for cmd in checked)
    assert limits[0] == gpu_check.FACTS_S
    # 75 s less the grace a stopped run gets: the eager runs' shares (12 and 15 s) are too short, the compiling
    # runs share what is left, 1.5 : 1.5
    assert [r[:2] for r in runs] == [("sac", "compile+cudagraphs"), ("td3", "compile+cudagraphs")]
    assert all(frames == 1000 + 2 * 500 for _, _, frames, _ in runs)
    record = json.loads((tmp_path / "results" / "gpu_throughput.json").read_text())
    assert [(s["step"].split(" (")[0], s["status"], s["detail"]) for s in record["steps"]] == [
        ("device facts", "timed out", f"timed out after {gpu_check.FACTS_S:.0f} s"),
        ("CUDA graph tests", "timed out", "timed out after 60 s"),  # the budget less a stopped run's grace
        ("throughput", "failed", "4 runs, 1 with a learning-phase figure")]
    assert [(r["algo"], r["mode"], r["status"]) for r in record["rows"]] == [
        ("sac", "eager", "skipped"), ("sac", "compile+cudagraphs", "failed"),
        ("td3", "eager", "skipped"), ("td3", "compile+cudagraphs", "done")]
    text = (tmp_path / "results" / "gpu_throughput.md").read_text()
    assert "Device: unknown (the facts step gave none). Commit: abc123." in text
    rows = table_rows(text)
    assert rows[1][:4] == ["SAC", "eager", "–", "skipped: 12 s of the budget for it, under the 25 s a run needs"]
    assert rows[4][-2:] == ["936", "0.75x"]  # 700 frames/s next to the published 936
    assert capsys.readouterr().err.startswith("error: 6 step(s) or run(s) gave no result: device facts: timed out")


def test_signal_stress_signals_a_run_and_tabulates_what_it_did(tmp_path, capsys):
    """The plumbing at the smallest size: a signal at once, before cc-train installs its handlers (the default
    action ends the process), one row with its exit, time and leftover processes, and the table."""
    from benchmarks import signal_stress

    out = tmp_path / "stress.json"
    status = signal_stress.main(["--collectors", "sync", "--moments", "1", "--at", "0", "--frames", "400",
                                 "--no-resume", "--json", str(out), "--markdown", str(tmp_path / "stress.md")])
    (row,) = json.loads(out.read_text())
    assert row["setting"] == "sync" and not row["finished_before_signal"] and not row["hung"]
    assert row["before_handlers"], "a signal at once comes before cc-train's handlers"
    assert row["exit"] == -15 and row["left_processes"] == 0, row  # killed by SIGTERM's default action
    assert status == 1 and not row["ok"], "a run killed before it could stop is not a clean stop"
    (line,) = [r for r in table_rows((tmp_path / "stress.md").read_text()) if r[0] == "sync"]
    trials, stopped, finished, before, in_time, exit_0 = line[1:7]
    assert (trials, stopped, finished, before, in_time, exit_0) == ("1", "0", "0", "1", "1", "0"), line
    assert line[-1] == "0 of 1", line
    handled = subprocess.Popen([sys.executable, "-c", "import signal, time\n"
                                "signal.signal(signal.SIGTERM, lambda *a: None)\nprint(flush=True)\ntime.sleep(30)"],
                               stdout=subprocess.PIPE, text=True)
    try:
        handled.stdout.readline()
        assert signal_stress.catches(handled.pid, signal.SIGTERM), "a handler installed is a handler caught"
        assert not signal_stress.catches(handled.pid, signal.SIGUSR1)
    finally:
        handled.kill()
        handled.communicate()
    text = (tmp_path / "stress.md").read_text()
    assert text.startswith("# SIGTERM 0 s after the start, per collector") and "1 moments per setting, each 0 s" in text


def test_process_exit_times_both_endings_and_writes_its_table(tmp_path):
    """The plumbing at the smallest size: one round of the exit measure, each ending timed, and the table."""
    from benchmarks import process_exit

    result = process_exit.main(["--measures", "exit", "--rounds", "1", "--json", str(tmp_path / "exit.json"),
                                "--markdown", str(tmp_path / "exit.md")])
    (row,) = result["rows"]
    assert row["measure"] == "exit" and 0 < row["end_after_s"] < 10 and 0 < row["python_s"] < 10
    assert row["ratio"] == pytest.approx(row["end_after_s"] / row["python_s"])
    (line,) = [r for r in table_rows((tmp_path / "exit.md").read_text()) if r[0] == "exit"]
    assert line[1:4] == [f"{row['python_s']:.2f}", f"{row['end_after_s']:.2f}", f"{row['ratio']:.2f}"]
    assert json.loads((tmp_path / "exit.json").read_text())[0]["measure"] == "exit"
