"""The training loop behind ``cc-train``: collect, store, update, evaluate, checkpoint, report.

:func:`train` prepares a run -- validation, the environments, the parts the algorithm's spec
declares, the :class:`~cc_torchrl.trainers.run_state.RunState` (restored on resume) -- and
hands it to :class:`TrainingRun`, whose loop is one named step per line. The steps' helpers live in
their own modules: signals (``cc_torchrl.trainers.signals``), output files
(``cc_torchrl.trainers.outputs``), resume checks (``cc_torchrl.trainers.resume``),
progress (``cc_torchrl.trainers.progress``), faults (``cc_torchrl.trainers.faults``). The
docs' architecture page draws the layers and the run state.

Reliability, in the order a run meets it:

- the config is validated (:func:`~cc_torchrl.configs.validation.validate`) and the
  environment checked (:func:`~cc_torchrl.envs.check_env`) before any work: a bad value raises
  :class:`ConfigError` or :class:`~cc_torchrl.envs.EnvError`, and nothing is written;
- ``resume=true`` continues from the newest intact checkpoint, with the same model and
  optimizer settings (a changed one is a :class:`ConfigError`);
- a NaN or Inf loss or gradient raises :class:`~cc_torchrl.trainers.update.NonFiniteError`
  with the loss term and the frame, before any update is applied from it, and no checkpoint
  is written after it; a NaN or Inf observation or reward is caught before it is stored;
- the loss diagnostics feed :class:`~cc_torchrl.trainers.health.HealthMonitor` at every
  ``logger.every`` frames (warnings, and ``health/<name>`` metrics);
- SIGTERM and SIGINT stop the run between updates, write a checkpoint and raise
  :class:`TrainingInterrupted`; checkpoints are atomic, so a SIGKILL at any moment loses at
  most what came after the newest one; an environment that raises or a collector worker that
  dies ends the run with a checkpoint of the progress so far.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import shutil
import signal
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import InitTracker

from cc_torchrl._words import one_line
from cc_torchrl.algorithms import spec_named
from cc_torchrl.configs.devices import resolve_device
from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.configs.validation import check_with_env, validate
from cc_torchrl.data import (MULTIPROCESS_COLLECTORS, NStepTransitions, anneal_priority_beta, make_collector,
                             make_replay_buffer, shutdown_collector)
from cc_torchrl.envs import check_env, env_spec, make_env, observation_stats
from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_policy, build_target_updater
from cc_torchrl.trainers.checkpoint import (CheckpointDamaged, best_checkpoint, load_checkpoint, read_manifest,
                                            remove_best, save_best, save_checkpoint)
from cc_torchrl.trainers.evaluation import evaluate, mean_std
from cc_torchrl.trainers.fault_translation import CollectorFaults
from cc_torchrl.trainers.faults import NonFiniteDataError, WorkerEnvGuard, find_non_finite
from cc_torchrl.trainers.health import HealthMonitor
from cc_torchrl.trainers.outputs import (check_logger, check_video_logger, make_logger, plot_curve, segment_summary,
                                         takes_videos, trim_csv_logs, write_json, writing)
from cc_torchrl.trainers.progress import Progress
from cc_torchrl.trainers.resume import check_frames_left, check_resume, resume_point
from cc_torchrl.trainers.run_state import RunState
from cc_torchrl.trainers.signals import StopSignals, TrainingInterrupted, hold_stop_signals, keep_stop_handlers
from cc_torchrl.trainers.update import NonFiniteError, UpdateStep

__all__ = ["TrainingInterrupted", "TrainingRun", "train", "resolve_device", "total_frames_of",
           "reads_episode_starts"]

log = logging.getLogger("cc_torchrl")

#: seconds a signal's stop gives the collector's workers to exit (TorchRL's shutdown: asked, then
#: terminated at 80% of it, killed at 95%); its default, 10 s, would spend a scheduler's grace period
SIGNAL_SHUTDOWN_S = 3.0


def total_frames_of(cfg: DictConfig) -> int:
    """``collector.total_frames``, or the environment's default budget when it is null."""
    total = cfg.collector.total_frames
    return int(cfg.env.default_frames if total is None else total)


def _health_monitor(cfg: DictConfig, loss, env) -> HealthMonitor:
    health = cfg.health
    return HealthMonitor(
        cfg.loss.gamma,
        action_dim=int(env.action_spec.shape[-1]),
        q_margin=health.q_margin,
        gap_ratio=health.gap_ratio,
        entropy_margin=health.entropy_margin,
        td_growth=health.td_growth,
        repeat_every=health.repeat_every,
        **spec_named(cfg.loss.name).health(loss, cfg),  # SAC: its entropy target, its temperature bounds
    )


class TrainingRun:
    """One process of a run: its loop, one named step per line, and the steps.

    Args:
        cfg: the validated config.
        run_dir: where the run writes.
        state: the run's state (restored, on resume).
        env, eval_env: the training and evaluation environments.
        policy: the acting policy.
        buffer: the replay buffer.
        total: the frame budget.
        resumed_from: the checkpoint this process continues, or ``None``.
        device: where the collector puts its batches.
    """

    def __init__(self, cfg, run_dir: Path, state: RunState, *, env, eval_env, policy, buffer, total: int,
                 resumed_from: Path | None, device, frame_shape: tuple[int, int, int] | None = None) -> None:
        self.cfg, self.run_dir, self.state, self.device = cfg, run_dir, state, device
        # the collector's environments track episode starts (is_init) where the policy reads them
        self.episode_starts = reads_episode_starts(policy)
        self.env, self.eval_env, self.policy, self.buffer, self.total = env, eval_env, policy, buffer, total
        # store what the loss reads (and the flags), not the policy's intermediate outputs
        self.stored_keys = {*state.loss.in_keys, ("next", "done"), ("next", "truncated")}
        self.n_step = cfg.loss.get("n_step", 1)
        if self.n_step > 1:  # the value estimator discounts an n-step transition's bootstrap by gamma^n
            self.stored_keys.add("steps_to_next_obs")
        self.last_ckpt = {"path": str(resumed_from) if resumed_from is not None else None, "frames": state.frames}
        with writing(f"the logs under {run_dir}", self.last_ckpt):
            self.logger = make_logger(cfg, run_dir)
        self.max_steps = cfg.env.max_episode_steps or env_spec(cfg.env.name).max_episode_steps or 1000
        self.multi = cfg.collector.name in MULTIPROCESS_COLLECTORS  # the environments run in worker processes
        self.ray = cfg.collector.name == "ray"  # Ray actors collect, here or on a cluster
        self.pushes = self.multi or self.ray  # the workers hold their own copy of the weights
        self.worker_errors = run_dir / ".worker_errors"  # what a worker's environment raised (multi_sync, async)
        # what the collector, its workers and the environments raise, as the run's one-line faults
        self.faults = CollectorFaults(cfg.env.name, cfg.collector.name, cfg.collector.num_workers, self.worker_errors,
                                      checkpoint=self.emergency_checkpoint, frames=lambda: self.state.frames,
                                      multi=self.multi)
        self.unsynced = 0  # updates since the workers last received the policy weights
        self.window: list = []
        frames = state.frames
        every_eval, every_ckpt = cfg.eval.every, cfg.checkpoint.every
        self.next_eval = (frames // every_eval + 1) * every_eval if cfg.eval.episodes > 0 else math.inf
        self.next_ckpt = (frames // every_ckpt + 1) * every_ckpt if every_ckpt > 0 else math.inf
        self.next_log = frames + cfg.logger.every
        self.best_return = self._best_so_far(resumed_from is not None)
        self.video = None  # eval.video: films the first episode of each evaluation
        if frame_shape is not None:
            from cc_torchrl.video import EpisodeRecorder

            logger = self.logger if takes_videos(cfg.logger.name) else None
            self.video = EpisodeRecorder(eval_env, frame_shape, logger=logger)

    # -- the loop ------------------------------------------------------------------------------

    def execute(self) -> dict:
        """Train to the budget; returns the summary (also written to ``summary.json``)."""
        # cc-train's signal handlers, active since start-up (a signal before this point stops the run here)
        with StopSignals.current() as self.stop:
            if self.stop.signum is not None:  # a signal during start-up: stop before any worker starts
                self.stop_on_signal()
            with self.faults.starting():
                self.collector = self._make_collector()
            self.watch = self.faults.attach(self.collector)
            self.state.start_segment()  # this segment's wall time, and its steps' seconds, count from here
            clock = self.state.clock
            batches = iter(self.collector)
            progress = Progress(self.total, self.state.frames)
            try:
                with (self.watch if self.multi else contextlib.nullcontext()), self.faults.running():
                    while self.state.frames < self.total and self.stop.signum is None:
                        with clock("collect"):
                            batch = self.collect(batches)
                        if batch is None:
                            break
                        with clock("store"):
                            self.store(batch)
                        with clock("update"):
                            self.update_networks(batch.numel())
                        self.report()
                        if self.stop.signum is not None:
                            break
                        self.evaluate_when_due()
                        self.checkpoint_when_due()
                        progress.update(self.state.frames, batch.numel(), self._last_return())
                    if self.stop.signum is not None:  # the checkpoint first, then the workers' shutdown
                        self.stop_on_signal()
            finally:
                progress.close()
                self._close_collector()
            return self.finish()

    # -- the steps -----------------------------------------------------------------------------

    def collect(self, batches):
        """The next batch from the collector (``None`` when it is exhausted); an environment error ends the run."""
        with self.faults.collecting(), self.watch.blocking():
            return next(batches, None)

    def store(self, batch) -> None:
        """Check the batch for NaN and Inf, then add it to the replay buffer."""
        flat = batch.reshape(-1)
        stored = flat.select(*self.stored_keys, strict=False)
        bad = find_non_finite(stored)
        if bad is not None:
            key, row, value = bad
            raise NonFiniteDataError(self.cfg.env.name, key, value, self.state.frames + row + 1,
                                     self.last_ckpt["path"])
        self.state.monitor.observe_rewards(flat["next", "reward"])
        self.buffer.extend(stored)
        self.state.frames += batch.numel()

    def update_networks(self, new_frames: int) -> None:
        """The updates the ``new_frames`` just stored have earned (``optim.utd_ratio`` each), stopping at a signal."""
        cfg, state = self.cfg, self.state
        if state.frames <= cfg.collector.init_random_frames or len(self.buffer) < cfg.optim.batch_size:
            return
        anneal_priority_beta(self.buffer, cfg.replay.beta, cfg.replay.beta_end, state.frames / self.total)
        state.credit += new_frames * cfg.optim.utd_ratio
        try:
            while state.credit >= 1 and self.stop.signum is None:
                self.watch.check()
                self.window.append(state.update_step(self.buffer))
                state.credit -= 1
                self.unsynced += 1
            if state.update_step.cudagraphs:  # the device-side record of this batch's updates
                state.update_step.check_finite()
        except NonFiniteError as err:
            err.frame, err.checkpoint = state.frames, self.last_ckpt["path"]
            raise
        if self.pushes and self.stop.signum is None and self.unsynced >= cfg.collector.sync_every:
            with self.watch.blocking():
                self.collector.update_policy_weights_()
            self.unsynced = 0

    def report(self) -> None:
        """Every ``logger.every`` frames: the training metrics, the health checks, frames/s, and each step's
        share of the wall time since the last report."""
        if self.state.frames < self.next_log or not self.window:
            return
        with self.state.clock("report"):
            self._report()

    def _report(self) -> None:
        state, window = self.state, self.window
        flags = state.monitor.check(window, state.frames) if self.cfg.health.enabled else {}
        shares = state.clock.window_shares()
        if self.logger is not None:
            with writing("the logs", self.last_ckpt):
                for key in window[-1].keys():
                    values = [w[key] for w in window if key in w.keys()]
                    self.logger.log_scalar(f"train/{key}", float(torch.stack(values).mean()), step=state.frames)
                for key, value in flags.items():
                    self.logger.log_scalar(key, value, step=state.frames)
                fps = (state.frames - state.resumed_from) / (time.perf_counter() - state.started)
                self.logger.log_scalar("train/fps", fps, step=state.frames)
                for phase, share in shares.items():
                    self.logger.log_scalar(f"time/{phase}_share", share, step=state.frames)
        window.clear()
        self.next_log = state.frames + self.cfg.logger.every

    def evaluate_when_due(self) -> None:
        if self.state.frames < self.next_eval:
            return
        with self.state.clock("evaluate"), self.faults.evaluating():  # an environment that raises ends the run
            self.evaluate()
        self.next_eval = (self.state.frames // self.cfg.eval.every + 1) * self.cfg.eval.every

    def evaluate(self) -> None:
        """``eval.episodes`` deterministic episodes; their mean and spread join the curve and the logs."""
        state = self.state
        around = None
        if self.video is not None:  # the first episode, filmed: videos/eval_frames_<N>.mp4
            videos = self.run_dir / "videos"
            with writing("videos/", self.last_ckpt):
                videos.mkdir(exist_ok=True)
            film = self.video.recording(videos / f"eval_frames_{state.frames:012d}.mp4", step=state.frames)

            def around(episode):
                return film if episode == 0 else None

        with writing("a video", self.last_ckpt) if around is not None else contextlib.nullcontext():
            returns = evaluate(self.eval_env, self.policy, self.cfg.eval.episodes, max_steps=self.max_steps,
                               around=around)
        mean, std = mean_std(returns)
        state.curve.append((state.frames, mean, std))
        if self.logger is not None:
            with writing("the logs", self.last_ckpt):
                self.logger.log_scalar("eval/return_mean", mean, step=state.frames)
                self.logger.log_scalar("eval/return_std", std, step=state.frames)
        if math.isfinite(mean) and mean > self.best_return:
            with writing("the best checkpoint", self.last_ckpt):
                save_best(self.run_dir, state.frames, mean, state.state_dict())
            self.best_return = mean

    def _best_so_far(self, resumed: bool) -> float:
        """The return of the best checkpoint a resumed run has (a new run drops an earlier run's)."""
        if not resumed:
            with writing("the checkpoints", self.last_ckpt):
                remove_best(self.run_dir)
            return -math.inf
        value = (self._best_summary() or {}).get("eval_return")
        return float(value) if isinstance(value, (int, float)) else -math.inf

    def _best_summary(self) -> dict | None:
        """``summary.json``'s ``best_checkpoint``: its folder (relative to the run), frames and return."""
        path = best_checkpoint(self.run_dir)
        if path is None:
            return None
        try:
            manifest = read_manifest(path)
        except CheckpointDamaged:
            return None
        return {"path": str(path.relative_to(self.run_dir)), "frames": int(manifest["frames"]),
                "eval_return": manifest.get("eval_return")}

    def checkpoint_when_due(self) -> None:
        if self.state.frames >= self.next_ckpt:
            with self.state.clock("checkpoint"):
                self.checkpoint()
            self.next_ckpt = (self.state.frames // self.cfg.checkpoint.every + 1) * self.cfg.checkpoint.every

    def checkpoint(self) -> str:
        """The run's state and its replay buffer, atomically; returns the checkpoint's path."""
        with writing("a checkpoint", self.last_ckpt):
            path = save_checkpoint(self.run_dir, self.state.frames, self.state.state_dict(), self.buffer,
                                   keep=self.cfg.checkpoint.keep)
        self.last_ckpt.update(path=str(path), frames=self.state.frames)
        return str(path)

    def emergency_checkpoint(self) -> tuple[str | None, bool]:
        """A checkpoint of the progress since the last one, if there is any; ``(path, written now)``."""
        frames, last = self.state.frames, self.last_ckpt
        if frames == last["frames"] and (last["path"] is not None or frames == 0):
            return last["path"], False
        return self.checkpoint(), True

    def stop_on_signal(self) -> None:
        """SIGTERM or SIGINT: a final checkpoint (unless the last one is of this frame), then stop."""
        log.warning("received %s at frame %d: writing a final checkpoint", signal.Signals(self.stop.signum).name,
                    self.state.frames)
        if self.last_ckpt["frames"] != self.state.frames or self.last_ckpt["path"] is None:
            self.checkpoint()
        raise TrainingInterrupted(self.stop.signum, self.state.frames, self.last_ckpt["path"])

    def finish(self) -> dict:
        """The final evaluation and checkpoint, the learning curve and ``summary.json``."""
        cfg, state = self.cfg, self.state
        segment = state.segment()
        if cfg.eval.episodes > 0 and (not state.curve or state.curve[-1][0] != state.frames):
            self.evaluate()
        if cfg.checkpoint.final or cfg.checkpoint.every > 0:
            self.checkpoint()
        final = state.curve[-1] if state.curve else (state.frames, math.nan, math.nan)
        if state.frames > state.resumed_from or not state.segments:
            state.segments.append(segment)
        summary = {
            "frames": state.frames,
            **segment_summary(state.segments),
            "eval_return_mean": final[1],
            "eval_return_std": final[2],
            "best_eval_return": max((c[1] for c in state.curve), default=math.nan),
            # checkpoints/best: the state of that evaluation (load_agent(run_dir, checkpoint="best"))
            "best_checkpoint": self._best_summary(),
            "resumed_from_frames": state.resumed_from,
            # every segment of the run: a resumed run adds one per resume
            "segments": state.segments,
            "seed": cfg.seed,
            # every seed the run derives from ``seed`` (the collector's is offset by the frames
            # it starts from, so a resumed run does not replay the first segment's episodes)
            "seeds": {"torch": cfg.seed, "env": cfg.seed, "eval_env": cfg.seed + 10_000,
                      "collector": cfg.seed + state.resumed_from, "replay": cfg.seed},
            "health_warnings": dict(state.monitor.counts),
            "loss": cfg.loss.name,
            "env": cfg.env.name,
        }
        with writing("the learning curve", self.last_ckpt):
            plot_curve(self.run_dir / "learning_curve.png", state.curve, f"{cfg.loss.name} on {cfg.env.name}")
        with writing("summary.json", self.last_ckpt):
            write_json(self.run_dir / "summary.json", summary)
        return summary

    # -- the collector -------------------------------------------------------------------------

    def _make_collector(self):
        cfg, frames = self.cfg, self.state.frames
        fpb = cfg.collector.frames_per_batch
        remaining = max(self.total - frames, 0)
        kwargs = dict(
            frames_per_batch=fpb,
            total_frames=remaining if remaining else fpb,
            init_random_frames=max(cfg.collector.init_random_frames - frames, 0),
            device=self.device,
            postproc=NStepTransitions(gamma=cfg.loss.gamma, n_steps=self.n_step) if self.n_step > 1 else None,
            # the environments carry what the policy reads (an InitTracker only for OU: reads_episode_starts);
            # TorchRL 0.15 would otherwise warn of a missing InitTracker for every policy (0.16 adds one)
            auto_register_policy_transforms=False,
        )
        # the collector's environment: collector.num_envs copies of the task, stepped as one batch
        make_copies = functools.partial(make_env, cfg.env.name, seed=cfg.seed,
                                        observation_stats=self.state.observation_stats,
                                        num_envs=cfg.collector.num_envs, vectorization=cfg.collector.vectorization,
                                        **_env_kwargs(cfg, track_episode_starts=self.episode_starts))
        if self.multi:
            shutil.rmtree(self.worker_errors, ignore_errors=True)
            with hold_stop_signals():
                collector = make_collector(cfg.collector.name, WorkerEnvGuard(make_copies, self.worker_errors),
                                           self.policy, num_workers=cfg.collector.num_workers, **kwargs)
        elif self.ray:  # Ray actors, here or on a cluster (the run directory may be far)
            # ray.init installs SIGTERM handlers of its own (one exits, one shuts Ray down): this run's stay.
            # Nothing is blocked: Ray's daemons, which would inherit the mask, answer its shutdown's SIGTERM
            # (blocked, they cost a second each: 5 s of a stop); Ray blocks SIGINT in them itself
            with keep_stop_handlers():
                collector = make_collector("ray", make_copies, self.policy, num_workers=cfg.collector.num_workers,
                                           ray_address=cfg.collector.get("ray_address"), **kwargs)
        else:
            env = self.env if cfg.collector.num_envs == 1 else make_copies()
            # cudagraphs on CUDA: TorchRL captures the acting policy too (it reads no value on the host:
            # tests), here only, where it shares the learner's weights in place
            capture = bool(cfg.cudagraphs) and torch.device(self.device).type == "cuda"
            collector = make_collector("sync", make_copies, self.policy, env=env, cudagraph_policy=capture,
                                       **kwargs)
        if self.stop.signum is None:  # a run stopped as its workers start does not wait for them (Ray's: 3 s)
            collector.set_seed(cfg.seed + frames)
        return collector

    def _close_collector(self) -> None:
        dead = self.watch.dead is not None
        if dead:  # the others are killed too: the run ends on the dead one
            for proc in getattr(self.collector, "procs", ()):
                if proc.is_alive():
                    proc.kill()
        # stopping on a signal or a dead worker: a straggling worker is terminated after a few seconds
        quick = dead or self.stop.signum is not None
        shutdown_collector(self.collector, timeout=SIGNAL_SHUTDOWN_S if quick else None)

    def _last_return(self) -> float | None:
        return self.state.curve[-1][1] if self.state.curve else None


def _env_kwargs(cfg: DictConfig, track_episode_starts: bool = False) -> dict:
    return dict(
        track_episode_starts=track_episode_starts,
        normalize_observations=cfg.env.normalize_observations,
        normalization_frames=cfg.env.normalization_frames,
        reward_scale=cfg.env.reward_scale,
        max_episode_steps=cfg.env.max_episode_steps,
    )


def _check_video(cfg: DictConfig) -> tuple[int, int, int] | None:
    """``eval.video=true`` (with evaluations): the frame shape, once the task is known to render and the video
    writer (and the logger's, for TensorBoard and W&B) to be installed; ``None`` otherwise."""
    if not cfg.eval.get("video", False) or cfg.eval.episodes == 0:
        return None
    from cc_torchrl.video import VideoError, check_video

    check_video_logger(cfg.logger.name)
    try:
        return check_video(cfg.env.name, "eval.video=true")
    except VideoError as err:
        raise ConfigError(str(err)) from None


def reads_episode_starts(policy) -> bool:
    """Whether a module of ``policy`` resets on TorchRL's episode-start flag (it has an ``is_init_key``,
    as TorchRL's and this package's Ornstein-Uhlenbeck modules do): the environments then carry an
    ``InitTracker``; the other policies' are spared its cost on every step (``benchmarks/env_step.py``)."""
    return any(getattr(module, "is_init_key", None) is not None for module in policy.modules())


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train as ``cfg`` says, writing logs, checkpoints, the curve and ``summary.json`` to ``run_dir``.

    Returns:
        The summary (also written to ``run_dir/summary.json``).

    Raises:
        ConfigError: a config value out of its range, keys that disagree, a missing device, or
            ``resume=true`` without an intact, compatible checkpoint; raised before anything is written.
        EnvError: an unknown environment or one whose spaces the pipeline cannot train on.
        NonFiniteError: a NaN or Inf loss or gradient; no update was applied from it, and no
            checkpoint or summary is written after it.
        ~cc_torchrl.trainers.faults.NonFiniteDataError: a NaN or Inf observation or reward, caught before it was stored.
        ~cc_torchrl.trainers.faults.EnvCrashError: the environment raised; a checkpoint of the progress
            before it was written.
        ~cc_torchrl.trainers.faults.WorkerDiedError: a collector worker ended; a checkpoint of the progress was written.
        ~cc_torchrl.trainers.faults.OutputError: the run directory could not be written (full, read-only, removed).
        TrainingInterrupted: SIGTERM or SIGINT; a final checkpoint was written, no summary.
    """
    run_dir = Path(run_dir)
    validate(cfg)
    check_logger(cfg.logger.name)
    device = resolve_device(cfg.device)
    if cfg.cudagraphs and device.type != "cuda":
        log.info("cudagraphs=true on %s: the update runs uncaptured (CUDA graphs need a CUDA device), with its "
                 "non-finite check after each collector batch", device)
    check_env(cfg.env.name)
    frame_shape = _check_video(cfg)
    total = total_frames_of(cfg)
    resume_from, saved = None, None
    if cfg.resume:
        resume_from, saved = resume_point(cfg, run_dir)
        check_resume(saved.get("config", {}), cfg, resume_from)
        check_frames_left(cfg, total, saved["frames"])

    torch.manual_seed(cfg.seed)
    stats = saved.get("observation_stats") if saved is not None else None
    env = make_env(cfg.env.name, seed=cfg.seed, observation_stats=stats, **_env_kwargs(cfg))
    stats = observation_stats(env)
    eval_env = make_env(cfg.env.name, seed=cfg.seed + 10_000, observation_stats=stats,
                        render_mode="rgb_array" if frame_shape is not None else None, **_env_kwargs(cfg))
    check_with_env(cfg, env)

    if cfg.replay.storage == "memmap":  # scratch files of an earlier process; a checkpoint holds its own copy
        shutil.rmtree(run_dir / "replay_memmap", ignore_errors=True)
    algorithm = spec_named(cfg.loss.name)
    loss = build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name).to(device)
    log.info("%s network paths: %s", type(loss).__name__, loss.network_paths)
    policy = build_policy(loss, cfg.loss, env, algorithm=algorithm)
    if reads_episode_starts(policy):  # the policy resets on the environment's episode-start flag (OU noise)
        env.append_transform(InitTracker())
    update = UpdateStep(
        loss,
        build_optimizers(loss, cfg.optim, algorithm=algorithm),
        build_target_updater(loss, cfg.target_updater, algorithm=algorithm),
        policy_delay=cfg.loss.policy_delay,
        max_grad_norm=cfg.optim.max_grad_norm,
        sequential=bool(cfg.loss.get("sequential", False)),
        compile=cfg.compile,
        cudagraphs=cfg.cudagraphs,
        algorithm=algorithm,
    )
    buffer = make_replay_buffer(
        cfg.replay.name,
        size=cfg.replay.size,
        batch_size=cfg.optim.batch_size,
        storage=cfg.replay.storage,
        alpha=cfg.replay.alpha,
        beta=cfg.replay.beta,
        eps=cfg.replay.eps,
        device=device,
        scratch_dir=run_dir / "replay_memmap",
        seed=cfg.seed,
    )
    state = RunState(OmegaConf.to_container(cfg, resolve=True), loss, update, _health_monitor(cfg, loss, env),
                     observation_stats=stats)
    if saved is not None:
        try:
            load_checkpoint(resume_from, buffer)
        except (CheckpointDamaged, OSError, ValueError, KeyError, RuntimeError) as err:
            raise ConfigError(f"resume=true but the replay buffer of {resume_from} cannot be loaded "
                              f"({type(err).__name__}: {one_line(err)[:200]}); expected a checkpoint "
                              "cc-train wrote with the same replay settings (or resume=false).") from None
        state.load_state_dict(saved)
        if cfg.logger.name == "csv":
            trim_csv_logs(run_dir / "logs", state.frames)
        log.info("resuming from %s (%d frames)", resume_from, state.frames)
    training = TrainingRun(cfg, run_dir, state, env=env, eval_env=eval_env, policy=policy, buffer=buffer,
                           total=total, resumed_from=resume_from, device=device, frame_shape=frame_shape)
    return training.execute()
