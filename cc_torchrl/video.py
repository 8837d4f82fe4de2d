"""Videos of episodes: TorchRL's renderer and recorder, written as MP4 files.

An :class:`EpisodeRecorder` adds three transforms to an environment built with
``render_mode="rgb_array"``: TorchRL's ``PixelRenderTransform`` (switched on
only while an episode is recorded), TorchRL's ``VideoRecorder``, and an
:class:`~torchrl.envs.ExcludeTransform` that keeps the frames out of the rollout. Rendering does
not touch the task's state or random numbers: a recorded episode is the episode that would have
run without it (``tests/test_video.py``). The recorder hands each video to a :class:`Mp4Sink`,
which writes the MP4 (PyAV's H.264 encoder, into a temporary file renamed into place) and passes
the video on to a TorchRL logger that takes videos (TensorBoard, W&B: their ``log_video``).

Writing MP4 files needs the ``video`` extra (``pip install 'cc_torchrl[video]'``: PyAV, and
pygame for gymnasium's classic-control tasks such as Pendulum-v1); MuJoCo tasks render without a
display with ``MUJOCO_GL=egl`` (or ``osmesa``). :func:`check_video` finds out, before any work,
whether a task can be filmed, and says in one line what is missing.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from cc_torchrl._words import one_line

__all__ = ["VideoError", "VIDEO_EXTRA", "check_video", "write_mp4", "read_mp4_frames", "Mp4Sink",
           "EpisodeRecorder", "render_fps"]

#: what installs the video writer (and pygame, which gymnasium's classic-control tasks render with)
VIDEO_EXTRA = "pip install 'cc_torchrl[video]'"


class VideoError(ValueError):
    """A video that cannot be made here (a missing package, a task that cannot render); one line."""


def _headless_pygame() -> None:
    """gymnasium's classic-control tasks draw into a pygame surface, which needs no display: without
    one, SDL's dummy video driver (set only if the user set none) keeps SDL from complaining."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def check_writer(what: str = "video") -> None:
    """Raise :class:`VideoError` naming the extra when PyAV (the MP4 writer) is missing."""
    if importlib.util.find_spec("av") is None:
        raise VideoError(f"{what} writes MP4 files with PyAV (the av package), which is not installed; expected "
                         f"it installed: {VIDEO_EXTRA}.")


def check_video(env_name: str, what: str = "video") -> tuple[int, int, int]:
    """Check, on a throwaway copy of the task, that ``env_name`` renders frames and the MP4 writer exists.

    ``what`` names the setting in the messages (``eval.video=true``, ``--video``).

    Returns:
        The shape of a frame, ``(height, width, 3)``.

    Raises:
        VideoError: PyAV is missing, the task needs a package to render (pygame: the extra is named),
            or it cannot render here (MuJoCo without an OpenGL back-end: ``MUJOCO_GL`` is named).

    Examples:
        >>> check_video("Pendulum-v1")
        (500, 500, 3)
    """
    import gymnasium as gym

    from cc_torchrl.envs import env_spec

    check_writer(what)
    spec = env_spec(env_name)
    mujoco = "mujoco" in str(spec.entry_point)
    _headless_pygame()
    env = None
    try:
        with warnings.catch_warnings():  # a back-end that fails warns too (GLFW without a display): the error says it
            warnings.simplefilter("ignore")
            env = gym.make(spec, render_mode="rgb_array", disable_env_checker=True)
            env.reset(seed=0)
            frame = env.render()
    except gym.error.DependencyNotInstalled as err:
        raise VideoError(f"{what} renders env.name={env_name!r}, which needs a package that is not installed "
                         f"({one_line(err)[:200]}); expected it installed: {VIDEO_EXTRA}.") from None
    except Exception as err:  # noqa: BLE001 - whatever the renderer raises, named in one line
        reason = f"{type(err).__name__}: {one_line(err)[:200]}"
        _release_quietly(err)
        if mujoco:
            gl = os.environ.get("MUJOCO_GL")
            raise VideoError(f"{what} renders env.name={env_name!r} with MuJoCo, which cannot render here with "
                             f"MUJOCO_GL={'unset' if gl is None else repr(gl)} ({reason}); expected MUJOCO_GL=egl (or "
                             "osmesa) and its OpenGL library, to render without a display.") from None
        raise VideoError(f"{what}: env.name={env_name!r} cannot render an rgb_array frame ({reason}); expected a task "
                         "whose render_mode='rgb_array' returns images.") from None
    finally:
        if env is not None:
            with contextlib.suppress(Exception), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env.close()
    shape = np.shape(frame)
    if len(shape) != 3 or shape[-1] != 3:
        raise VideoError(f"{what}: env.name={env_name!r} renders frames of shape {shape}; expected (height, width, 3) "
                         "RGB images.")
    return tuple(int(n) for n in shape)


def _release_quietly(err: BaseException) -> None:
    """Free what a failed renderer left in ``err``'s frames now, without the message its ``__del__`` would print
    (gymnasium's MuJoCo viewer, half-built, raises there: a second, misleading line)."""
    import gc
    import sys
    import traceback

    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        traceback.clear_frames(err.__traceback__)
        err.__traceback__ = None
        gc.collect()
    finally:
        sys.unraisablehook = hook


def render_fps(env, default: int = 30) -> int:
    """The frame rate of the task's own rendering (gymnasium's ``metadata["render_fps"]``), or ``default``."""
    base = getattr(env, "base_env", env)
    metadata = getattr(getattr(base, "_env", None), "metadata", None) or {}
    fps = metadata.get("render_fps")
    return int(round(fps)) if isinstance(fps, (int, float)) and fps > 0 else default


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp{path.suffix}")


def write_mp4(path: str | Path, frames, fps: int = 30) -> Path:
    """Write ``frames`` (``[T, H, W, 3]`` uint8, a tensor or an array) as an H.264 MP4 at ``fps``.

    The file is written under a temporary name and renamed into place: a failed write leaves no
    partial file. Odd sizes are padded by one pixel (H.264's 4:2:0 needs even ones).

    Examples:
        >>> import tempfile
        >>> path = write_mp4(Path(tempfile.mkdtemp()) / "a.mp4", np.zeros((5, 32, 48, 3), np.uint8))
        >>> read_mp4_frames(path)
        5
    """
    import av

    path = Path(path)
    video = torch.as_tensor(np.asarray(frames)).to(torch.uint8)
    if video.dim() != 4 or video.shape[-1] != 3 or video.shape[0] == 0:
        raise ValueError(f"frames of shape {tuple(video.shape)} are not supported; expected [T, H, W, 3], T >= 1.")
    pad_h, pad_w = video.shape[1] % 2, video.shape[2] % 2
    if pad_h or pad_w:
        video = torch.nn.functional.pad(video.permute(0, 3, 1, 2), (0, pad_w, 0, pad_h)).permute(0, 2, 3, 1)
    tmp = _tmp_name(path)
    try:
        with av.open(str(tmp), mode="w", format="mp4") as container:
            # x264's veryfast preset: a quarter of the default's time, files of about the same size
            stream = container.add_stream("libx264", rate=int(fps), options={"preset": "veryfast"})
            stream.height, stream.width = int(video.shape[1]), int(video.shape[2])
            stream.pix_fmt = "yuv420p"
            for frame in video.numpy():
                for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_mp4_frames(path: str | Path) -> int:
    """The number of frames an MP4 file decodes to (it plays: every frame decodes)."""
    import av

    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))


class Mp4Sink:
    """Where a ``VideoRecorder`` dumps its video: an MP4 file at ``path``, then the
    ``logger``'s ``log_video`` (TorchRL's TensorBoard and W&B loggers; ``None``: the file only).

    Args:
        fps: the frame rate of the files.
        logger: a TorchRL logger that takes videos, or ``None``.
    """

    def __init__(self, fps: int = 30, logger=None) -> None:
        self.fps, self.logger = fps, logger
        #: the file the next video goes to
        self.path: Path | None = None
        #: the files written so far
        self.written: list[Path] = []

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs) -> None:
        """``video``: ``[1, T, C, H, W]`` uint8, as TorchRL's recorder hands it over."""
        if self.path is None:
            raise RuntimeError("Mp4Sink.log_video: no file to write (set path first).")
        fps = int(kwargs.pop("fps", self.fps))
        frames = video[0].permute(0, 2, 3, 1)  # [T, H, W, C]
        self.written.append(write_mp4(self.path, frames, fps=fps))
        self.path = None
        if self.logger is not None:
            self.logger.log_video(name, video, step=step, fps=fps)


class EpisodeRecorder:
    """Record chosen episodes of ``env`` (built with ``render_mode="rgb_array"``) as MP4 files.

    Args:
        env: the TorchRL environment; three transforms are appended to it (see the module's docstring).
        frame_shape: the shape of a rendered frame (:func:`check_video` returns it): the pixels' spec,
            declared without rendering (TorchRL's renderer would reset the task to find it out).
        logger: a TorchRL logger that takes videos too, or ``None``.
        tag: the video's name in that logger.

    Examples:
        >>> from cc_torchrl.envs import make_env
        >>> import tempfile
        >>> env = make_env("Pendulum-v1", seed=0, render_mode="rgb_array", max_episode_steps=5)
        >>> recorder = EpisodeRecorder(env, check_video("Pendulum-v1"))
        >>> with recorder.recording(Path(tempfile.mkdtemp()) / "episode.mp4"):
        ...     _ = env.rollout(5)
        >>> read_mp4_frames(recorder.sink.written[-1])  # the first frame, then one per step
        6
    """

    def __init__(self, env, frame_shape: tuple[int, int, int], *, logger=None, tag: str = "eval/video") -> None:
        from torchrl.data import Unbounded
        from torchrl.envs import ExcludeTransform
        from torchrl.record import PixelRenderTransform, VideoRecorder

        class _Render(PixelRenderTransform):
            """TorchRL's renderer, declaring its frames' spec without resetting the task to render one."""

            def transform_observation_spec(self, observation_spec):
                observation_spec[self.out_keys[0]] = Unbounded(shape=frame_shape, dtype=torch.uint8,
                                                               device=observation_spec.device)
                return observation_spec

        _headless_pygame()
        self.sink = Mp4Sink(render_fps(env), logger)
        self.render = _Render()
        self.render.switch(False)
        self.recorder = VideoRecorder(self.sink, tag, skip=1, fps=self.sink.fps)
        self.recorder.set_missing_tolerance(True)  # no frames while the renderer is off
        env.append_transform(self.render)
        env.append_transform(self.recorder)
        env.append_transform(ExcludeTransform("pixels"))

    @contextlib.contextmanager
    def recording(self, path: str | Path, step: int | None = None):
        """Render every frame inside the block, then write them to ``path`` (and to the logger, at ``step``)."""
        self.render.switch(True)
        try:
            yield
        except BaseException:
            self.recorder.obs, self.recorder.count = [], 0  # an episode that failed leaves no video
            raise
        finally:
            self.render.switch(False)
        self.sink.path = Path(path)
        self.recorder.dump(step=step)
