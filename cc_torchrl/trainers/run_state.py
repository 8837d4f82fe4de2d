"""The run's state: everything a checkpoint holds besides the replay buffer, in one object."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

from cc_torchrl.trainers.timing import PhaseClock

__all__ = ["RunState"]


@dataclass
class RunState:
    """What a run has done so far, and the stateful parts that carry it.

    ``state_dict()`` is a checkpoint's state file; ``load_state_dict()`` restores a run from
    it (the replay buffer is saved beside it, see ``cc_torchrl.trainers.checkpoint``).

    Args:
        config: the run's resolved config, saved so that a resume can check and restore it.
        loss: the loss module (networks, targets, temperature).
        update_step: the :class:`~cc_torchrl.trainers.UpdateStep` that runs the updates (optimizers, update
            count, target updater).
        monitor: the :class:`~cc_torchrl.trainers.health.HealthMonitor`.
        observation_stats: the observation normalization's statistics (``None`` without it).

    Attributes:
        frames: environment frames collected.
        resumed_from: the frames this process started from (0 for a fresh run).
        credit: updates owed to the frames collected (``optim.utd_ratio`` per frame).
        curve: ``(frames, mean return, std)`` of every evaluation.
        segments: frames and wall time of each earlier process of the run.
        clock: the seconds of each step of the loop in this process
            (:class:`~cc_torchrl.trainers.timing.PhaseClock`).
    """

    config: dict
    loss: torch.nn.Module
    update_step: object
    monitor: object
    observation_stats: dict | None = None
    frames: int = 0
    resumed_from: int = 0
    credit: float = 0.0
    curve: list = field(default_factory=list)
    segments: list = field(default_factory=list)
    started: float = field(default_factory=time.perf_counter)
    clock: PhaseClock = field(default_factory=PhaseClock)

    def start_segment(self) -> None:
        """This process's segment starts now: its wall time and its steps' seconds count from here."""
        self.started, self.clock = time.perf_counter(), PhaseClock()

    @property
    def updates(self) -> int:
        """Gradient updates made so far (the update step's count)."""
        return self.update_step.num_updates

    def segment(self) -> dict:
        """This process's segment of the run: the frames it collected, its wall time, frames/s and the
        seconds of each step of the loop."""
        wall = time.perf_counter() - self.started
        return {"from_frames": self.resumed_from, "to_frames": self.frames, "wall_time_s": round(wall, 3),
                "fps": round((self.frames - self.resumed_from) / wall, 2) if wall > 0 else None,
                "phase_seconds": {phase: round(value, 3) for phase, value in self.clock.seconds.items()}}

    def state_dict(self) -> dict:
        """Everything to continue the run from here (the replay buffer aside)."""
        return {
            "frames": self.frames,
            "loss": self.loss.state_dict(),
            "update": self.update_step.state_dict(),
            "rng": torch.get_rng_state(),
            "curve": self.curve,
            "credit": self.credit,
            "health": self.monitor.state_dict(),
            "observation_stats": self.observation_stats,
            "segments": [*self.segments, self.segment()],
            "config": self.config,
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from ``state`` (a :meth:`state_dict`): this process starts a new segment."""
        self.loss.load_state_dict(state["loss"])
        # the optimizers' moments are the checkpoint's, their learning rates the ones given now
        # (a resume may change optim.lr and the like)
        rates = {key: [group["lr"] for group in opt.param_groups] for key, opt in self.update_step.optimizers.items()}
        self.update_step.load_state_dict(state["update"])
        for key, opt in self.update_step.optimizers.items():
            for group, lr in zip(opt.param_groups, rates[key], strict=True):
                group["lr"] = lr
        torch.set_rng_state(state["rng"])
        self.frames = self.resumed_from = state["frames"]
        self.curve = [tuple(point) for point in state["curve"]]
        self.credit = state.get("credit", 0.0)
        self.segments = [dict(s) for s in state.get("segments", [])]
        if "health" in state:
            self.monitor.load_state_dict(state["health"])
        self.start_segment()
