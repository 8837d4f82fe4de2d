"""cc-eval: evaluate, film and export a run's checkpoint; every bad input exits 2 with one line, writing nothing."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cc_torchrl import load_agent
from cc_torchrl.eval import main
from cc_torchrl.video import read_mp4_frames
from tests.agent_runs import trained_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return trained_run(tmp_path_factory, "sac_video")


@pytest.fixture
def copy(run, tmp_path):
    """A copy of the run, for the tests that write into it or damage it."""
    shutil.copytree(run[0], tmp_path / "run")
    return tmp_path / "run"


def _files(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def test_cc_eval_evaluates_and_films_the_episodes(copy, capsys):
    assert main([str(copy), "--episodes", "3", "--video"]) == 0
    out = capsys.readouterr().out
    assert "sac on Pendulum-v1, checkpoint frames_000000000300 (300 frames)" in out
    assert "return  mean" in out and "std" in out and "min" in out
    assert "length  mean 50.0  std 0.0  min 50  max 50" in out
    record = json.loads((copy / "eval" / "eval.json").read_text())
    assert record["frames"] == 300 and record["seed"] == 10_000 and record["episodes"] == 3
    assert len(record["returns"]) == 3 and record["lengths"] == [50, 50, 50]
    assert record["return_mean"] == pytest.approx(sum(record["returns"]) / 3)
    assert sorted(p.name for p in (copy / "eval").iterdir()) == ["episode_000.mp4", "episode_001.mp4",
                                                                  "episode_002.mp4", "eval.json"]
    # playable: every frame decodes, the first one and one per step
    assert [read_mp4_frames(copy / "eval" / f"episode_{i:03d}.mp4") for i in range(3)] == [51, 51, 51]
    # --video-episodes: fewer films; the earlier ones are replaced
    assert main([str(copy), "--episodes", "2", "--video", "--video-episodes", "1", "--seed", "3"]) == 0
    assert sorted(p.name for p in (copy / "eval").iterdir()) == ["episode_000.mp4", "eval.json"]
    assert json.loads((copy / "eval" / "eval.json").read_text())["seed"] == 3


def test_cc_eval_best_replays_the_best_evaluation(run, copy, capsys):
    """The best checkpoint's episodes on the run's evaluation seed: the first is the run's first evaluation."""
    _, summary = run
    assert main([str(copy), "--checkpoint", "best", "--episodes", "2"]) == 0
    record = json.loads((copy / "eval" / "eval.json").read_text())
    best = summary["best_checkpoint"]
    assert record["frames"] == best["frames"] and record["checkpoint"].endswith("checkpoints/best")
    assert record["returns"][best["frames"] // 150 - 1] == best["eval_return"]


def test_cc_eval_exports_the_agent_s_actions(copy, tmp_path, capsys):
    out = tmp_path / "p.pt2"
    assert main([str(copy), "--export", str(out)]) == 0
    assert "observation [B, 3] -> action [B, 1]" in capsys.readouterr().out
    assert not (copy / "eval").exists()  # --export evaluates nothing
    program = torch.export.load(str(out)).module()
    agent = load_agent(copy)
    obs = torch.randn(5, 3)
    assert torch.equal(program(obs), agent.act(obs))


def _refused(capsys, argv, pattern):
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("cc-eval: error: ")
    import re

    assert re.search(pattern, lines[0]), lines[0]


def test_bad_input_exits_2_with_one_line_and_writes_nothing(copy, tmp_path, capsys, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(capsys, [str(empty)], r"holds no checkpoint .*expected the directory of a cc-train run")
    _refused(capsys, [str(copy), "--episodes", "0"], r"--episodes=0 is not supported; expected an integer >= 1\.")
    _refused(capsys, [str(copy), "--episodes", "many"], r"invalid int value: 'many'")
    _refused(capsys, [str(copy), "--video-episodes", "2"], r"--video-episodes=2 without --video")
    _refused(capsys, [str(copy), "--device", "tpu"], r"--device='tpu' is not supported \(.*\); expected auto, cpu")
    _refused(capsys, [str(copy), "--export", str(tmp_path / "no" / "p.pt2")],
             r"--export='.*/no/p.pt2' cannot be written \(its directory .* does not exist")
    monkeypatch.setitem(sys.modules, "pygame", None)  # a machine without the video extra's pygame
    _refused(capsys, [str(copy), "--video"], r"--video renders env.name='Pendulum-v1', which needs a package that "
                                             r"is not installed .*; expected it installed: pip install "
                                             r"'cc_torchrl\[video\]'")
    monkeypatch.undo()
    shutil.rmtree(copy / "checkpoints" / "best")
    _refused(capsys, [str(copy), "--checkpoint", "best"], r"checkpoint='best' but .* has no best checkpoint")
    for name in ("frames_000000000150", "frames_000000000300"):
        with open(copy / "checkpoints" / name / "state.pt", "r+b") as f:
            f.truncate(10)
    _refused(capsys, [str(copy)], r"checkpoint='last': no checkpoint in .* is intact")
    _refused(capsys, [str(copy), "--checkpoint", str(copy / "checkpoints" / "frames_000000000150")],
             r"is damaged: state.pt is 10 bytes")
    assert not (copy / "eval").exists() and not (tmp_path / "no").exists()
    assert [p for p in _files(tmp_path) if ".tmp" in p] == []


def test_a_mujoco_task_that_cannot_render_names_mujoco_gl(monkeypatch):
    import mujoco  # noqa: F401 - imported as it is (the variable is read again when a renderer starts)

    from cc_torchrl.video import VideoError, check_video

    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    with pytest.raises(VideoError, match=r"--video renders env.name='InvertedPendulum-v5' with MuJoCo, which cannot "
                                         r"render here with MUJOCO_GL='no-such-backend' .*; expected MUJOCO_GL=egl"):
        check_video("InvertedPendulum-v5", "--video")


def test_the_console_script_answers_help():
    script = Path(sys.executable).with_name("cc-eval")
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "--video" in result.stdout and "--export" in result.stdout and "RUN_DIR" in result.stdout
