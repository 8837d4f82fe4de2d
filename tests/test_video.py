"""Videos: a filmed episode is the episode that runs without the camera; MP4 files are written whole or not at all."""

import numpy as np
import pytest
from tensordict.nn import TensorDictModule

from cc_torchrl.envs import make_env
from cc_torchrl.trainers.evaluation import run_episodes
from cc_torchrl.video import EpisodeRecorder, check_video, read_mp4_frames, write_mp4


def _policy():
    return TensorDictModule(lambda obs: obs[..., 1:2].clamp(-2, 2), ["observation"], ["action"])


def test_filming_an_episode_leaves_the_episodes_as_they_were(tmp_path):
    plain = make_env("Pendulum-v1", seed=5, max_episode_steps=20)
    expected = run_episodes(plain, _policy(), 3)
    filmed = make_env("Pendulum-v1", seed=5, max_episode_steps=20, render_mode="rgb_array")
    recorder = EpisodeRecorder(filmed, check_video("Pendulum-v1"))
    path = tmp_path / "second.mp4"
    got = run_episodes(filmed, _policy(), 3, around=lambda i: recorder.recording(path) if i == 1 else None)
    assert got == expected and got[0][0] != got[1][0]
    assert recorder.sink.written == [path] and read_mp4_frames(path) == 21
    assert sorted(p.name for p in tmp_path.iterdir()) == ["second.mp4"]


def test_a_video_is_written_whole_or_not_at_all(tmp_path):
    path = write_mp4(tmp_path / "odd.mp4", np.full((3, 31, 45, 3), 200, np.uint8), fps=10)  # odd sizes padded
    assert read_mp4_frames(path) == 3
    with pytest.raises(ValueError, match=r"frames of shape \(3, 8, 8\) are not supported; expected \[T, H, W, 3\]"):
        write_mp4(tmp_path / "bad.mp4", np.zeros((3, 8, 8), np.uint8))
    with pytest.raises(OSError):
        write_mp4(tmp_path / "missing" / "a.mp4", np.zeros((2, 8, 8, 3), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["odd.mp4"]


def test_eval_video_with_a_logger_that_cannot_take_videos_is_refused_before_any_work(tmp_path, monkeypatch):
    import sys

    from cc_torchrl.configs import ConfigError
    from cc_torchrl.trainers.loop import train
    from tests.conftest import compose_config, tiny

    monkeypatch.setitem(sys.modules, "moviepy", None)  # a machine without moviepy
    cfg = compose_config(tiny(["eval.video=true", "logger=tensorboard"]))
    with pytest.raises(ConfigError, match=r"eval.video=true with logger=tensorboard hands each video to tensorboard "
                                          r"through moviepy<2, which is not installed; expected it installed"):
        train(cfg, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_logger_that_takes_videos_gets_each_one_after_its_file(tmp_path):
    import torch

    from cc_torchrl.video import Mp4Sink

    class Logger:  # the part of TorchRL's TensorBoard and W&B loggers the sink calls
        calls = []

        def log_video(self, name, video, step=None, **kwargs):
            self.calls.append((name, tuple(video.shape), step, kwargs, sorted(p.name for p in tmp_path.iterdir())))

    sink = Mp4Sink(fps=12, logger=Logger())
    sink.path = tmp_path / "eval.mp4"
    sink.log_video("eval/video", torch.zeros(1, 4, 3, 16, 16, dtype=torch.uint8), step=150)
    assert Logger.calls == [("eval/video", (1, 4, 3, 16, 16), 150, {"fps": 12}, ["eval.mp4"])]
    assert read_mp4_frames(tmp_path / "eval.mp4") == 4
