"""The training loop behind ``cc-train``: collect, store, update, evaluate, checkpoint, report.

Reliability, in the order a run meets it:

- the config is validated (:func:`~cc_torchrl.configs.schema.validate`) and the environment
  checked (:func:`~cc_torchrl.envs.check_env`) before any work: a bad value raises
  :class:`ConfigError` or :class:`~cc_torchrl.envs.EnvError`, and nothing is written;
- ``resume=true`` continues from the newest complete checkpoint, with the same model and
  optimizer settings (a changed one is a :class:`ConfigError`);
- a NaN or Inf loss or gradient raises :class:`~cc_torchrl.trainers.update.NonFiniteError`
  with the loss term and the frame, before any update is applied from it, and no checkpoint
  is written after it;
- the loss diagnostics feed :class:`~cc_torchrl.trainers.health.HealthMonitor` at every
  ``logger.every`` frames (warnings, and ``health/<name>`` metrics);
- SIGTERM and SIGINT finish the current batch, write a checkpoint and raise
  :class:`TrainingInterrupted`; checkpoints are atomic, so a SIGKILL at any moment loses at
  most what came after the newest one.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import json
import logging
import math
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from cc_torchrl.configs.schema import ConfigError, resolve_device, validate
from cc_torchrl.data import anneal_priority_beta, make_replay_buffer
from cc_torchrl.envs import check_env, env_spec, make_env, observation_stats
from cc_torchrl.objectives import SACLoss
from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_policy, build_target_updater
from cc_torchrl.trainers.checkpoint import CheckpointDamaged, load_checkpoint, save_checkpoint
from cc_torchrl.trainers.evaluation import evaluate, mean_std
from cc_torchrl.trainers.faults import (EnvCrashError, NonFiniteDataError, OutputError, WorkerDiedError, WorkerWatch,
                                        env_call, find_non_finite)
from cc_torchrl.trainers.health import HealthMonitor
from cc_torchrl.trainers.progress import Progress
from cc_torchrl.trainers.resume import check_frames_left, check_resume, resume_point
from cc_torchrl.trainers.update import NonFiniteError, UpdateStep

__all__ = ["ConfigError", "TrainingInterrupted", "train", "resolve_device", "total_frames_of"]

log = logging.getLogger("cc_torchrl")


class TrainingInterrupted(Exception):
    """SIGTERM or SIGINT stopped the run after a final checkpoint; ``resume=true`` continues it."""

    def __init__(self, signum: int, frames: int, checkpoint: str | None) -> None:
        super().__init__(signum, frames, checkpoint)
        self.signum, self.frames, self.checkpoint = signum, frames, checkpoint

    def __str__(self) -> str:
        name = signal.Signals(self.signum).name
        return (
            f"stopped by {name} at frame {self.frames}; checkpoint written to {self.checkpoint}; "
            "run again with resume=true (and the same hydra.run.dir) to continue."
        )


def total_frames_of(cfg: DictConfig) -> int:
    """``collector.total_frames``, or the environment's default budget when it is null."""
    total = cfg.collector.total_frames
    return int(cfg.env.default_frames if total is None else total)


_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def _check_logger(name: str) -> None:
    package = _LOGGER_PACKAGES.get(name)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ConfigError(f"logger={name} needs the {package} package: pip install 'cc_torchrl[{name}]'.")


def _row_step(line: str) -> int | None:
    """The step of a CSV row, or ``None`` for a row cut short (by a full disk, or a kill mid-write)."""
    try:
        return int(float(line.split(",", 1)[0]))
    except ValueError:
        return None


def _trim_csv_logs(log_dir: Path, frames: int) -> None:
    """Drop the CSV rows logged after ``frames`` (by a run killed after its last checkpoint), and any
    row cut short."""
    for path in log_dir.rglob("*.csv"):
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if line.endswith("\n") and _row_step(line) is not None
                and _row_step(line) <= frames]
        if len(kept) != len(lines):
            tmp = path.with_suffix(".csv.tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, path)


def _strict(value):
    """NaN and infinities as ``null``: strict JSON, readable by any tool."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(_strict(data), f, indent=2, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@contextlib.contextmanager
def _workers_ignore_stop_signals():
    """Start worker processes with SIGINT and SIGTERM ignored (an ignored signal stays ignored
    across fork and exec), so that Ctrl-C, which reaches the whole process group, stops the
    main process between batches instead of killing the workers under it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in _StopSignals.SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class _StopSignals:
    """While active, SIGTERM and SIGINT only set :attr:`signum`; the loop stops between batches.

    A second SIGINT raises ``KeyboardInterrupt`` at once (Ctrl-C twice: stop without waiting).
    Signal handlers can only be installed from the main thread; elsewhere this does nothing.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if signum == signal.SIGINT and self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def _make_logger(cfg: DictConfig, run_dir: Path):
    name = cfg.logger.name
    if name == "none":
        return None
    if name == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name="logs", log_dir=str(run_dir))
    if name == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="logs", log_dir=str(run_dir))
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(
        exp_name=run_dir.name, save_dir=str(run_dir), project=cfg.logger.project, offline=cfg.logger.mode == "offline"
    )


def _plot_curve(path: Path, curve: list[tuple[int, float, float]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    if curve:
        frames, means, stds = zip(*curve, strict=True)
        ax.plot(frames, means, marker="o")
        ax.fill_between(frames, [m - s for m, s in zip(means, stds, strict=True)],
                        [m + s for m, s in zip(means, stds, strict=True)], alpha=0.2)
    ax.set_xlabel("environment frames")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _health_monitor(cfg: DictConfig, loss, env) -> HealthMonitor:
    health = cfg.health
    sac = isinstance(loss, SACLoss)
    learned_alpha = sac and not loss.fixed_alpha
    return HealthMonitor(
        cfg.loss.gamma,
        action_dim=int(env.action_spec.shape[-1]),
        target_entropy=float(loss.target_entropy) if sac else None,
        alpha_bounds=(cfg.loss.min_alpha, cfg.loss.max_alpha) if learned_alpha else None,
        q_margin=health.q_margin,
        gap_ratio=health.gap_ratio,
        entropy_margin=health.entropy_margin,
        td_growth=health.td_growth,
        repeat_every=health.repeat_every,
    )


@contextlib.contextmanager
def _writing(what: str, last_ckpt: dict):
    """Turn an ``OSError`` while writing ``what`` into an :class:`OutputError` (one line)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as err:
        raise OutputError(what, err, last_ckpt["path"]) from err


def _segment_summary(segments: list[dict]) -> dict:
    wall = sum(s["wall_time_s"] for s in segments)
    frames = sum(s["to_frames"] - s["from_frames"] for s in segments)
    return {"wall_time_s": round(wall, 3), "fps": round(frames / wall, 2) if wall > 0 else None}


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
    from torchrl.collectors import Collector, MultiSyncCollector

    run_dir = Path(run_dir)
    validate(cfg)
    _check_logger(cfg.logger.name)
    device = resolve_device(cfg.device)
    check_env(cfg.env.name)
    total = total_frames_of(cfg)
    resume_from, state = None, None
    if cfg.resume:
        resume_from, state = resume_point(cfg, run_dir)
        check_resume(state.get("config", {}), cfg, resume_from)
        check_frames_left(cfg, total, state["frames"])

    torch.manual_seed(cfg.seed)
    env_kwargs = dict(
        normalize_observations=cfg.env.normalize_observations,
        normalization_frames=cfg.env.normalization_frames,
        reward_scale=cfg.env.reward_scale,
        max_episode_steps=cfg.env.max_episode_steps,
    )
    stats = state.get("observation_stats") if state is not None else None
    env = make_env(cfg.env.name, seed=cfg.seed, observation_stats=stats, **env_kwargs)
    stats = observation_stats(env)
    eval_env = make_env(cfg.env.name, seed=cfg.seed + 10_000, observation_stats=stats, **env_kwargs)

    if cfg.replay.storage == "memmap":  # scratch files of an earlier process; a checkpoint holds its own copy
        shutil.rmtree(run_dir / "replay_memmap", ignore_errors=True)
    try:  # the builders check what the schema cannot (e.g. OU noise on unequal action scales)
        loss = build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name).to(device)
        policy = build_policy(loss, cfg.loss, env)
        update = UpdateStep(
            loss,
            build_optimizers(loss, cfg.optim),
            build_target_updater(loss, cfg.target_updater),
            policy_delay=cfg.loss.policy_delay,
            max_grad_norm=cfg.optim.max_grad_norm,
            sequential=bool(cfg.loss.get("sequential", False)),
            compile=cfg.compile,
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
        monitor = _health_monitor(cfg, loss, env)
    except ValueError as err:
        raise ConfigError(" ".join(str(err).split())) from err

    # store what the loss reads (and the flags), not the policy's intermediate outputs
    stored_keys = {*loss.in_keys, ("next", "done"), ("next", "truncated")}
    frames, curve, resumed_from, credit, segments = 0, [], 0, 0.0, []
    if state is not None:
        try:
            load_checkpoint(resume_from, buffer)
        except (CheckpointDamaged, OSError, ValueError, KeyError, RuntimeError) as err:
            raise ConfigError(f"resume=true but the replay buffer of {resume_from} cannot be loaded "
                              f"({type(err).__name__}: {' '.join(str(err).split())[:200]}); expected a checkpoint "
                              "cc-train wrote with the same replay settings (or resume=false).") from None
        loss.load_state_dict(state["loss"])
        update.load_state_dict(state["update"])
        torch.set_rng_state(state["rng"])
        frames = resumed_from = state["frames"]
        curve = [tuple(point) for point in state["curve"]]
        credit = state.get("credit", 0.0)
        segments = [dict(s) for s in state.get("segments", [])]
        if "health" in state:
            monitor.load_state_dict(state["health"])
        if cfg.logger.name == "csv":
            _trim_csv_logs(run_dir / "logs", frames)
        log.info("resuming from %s (%d frames)", resume_from, frames)

    last_ckpt = {"path": str(resume_from) if resume_from is not None else None, "frames": frames}
    with _writing(f"the logs under {run_dir}", last_ckpt):
        logger = _make_logger(cfg, run_dir)
    max_steps = cfg.env.max_episode_steps or env_spec(cfg.env.name).max_episode_steps or 1000
    fpb = cfg.collector.frames_per_batch
    remaining = max(total - frames, 0)
    collector_kwargs = dict(
        frames_per_batch=fpb,
        total_frames=remaining if remaining else fpb,
        init_random_frames=max(cfg.collector.init_random_frames - frames, 0),
        device=device,
    )
    multi = cfg.collector.name == "multi_sync"
    try:
        if multi:
            factory = functools.partial(make_env, cfg.env.name, seed=cfg.seed, observation_stats=stats, **env_kwargs)
            with _workers_ignore_stop_signals():
                collector = MultiSyncCollector([factory] * cfg.collector.num_workers, policy, **collector_kwargs)
        else:
            collector = Collector(env, policy, **collector_kwargs)
        collector.set_seed(cfg.seed + frames)
    except Exception as err:  # noqa: BLE001 - the environment's first reset runs here
        call = env_call(err)
        if call is None:
            raise
        raise EnvCrashError(cfg.env.name, call, err, frames, last_ckpt["path"], False) from err

    start = time.perf_counter()
    progress = Progress(total, frames)
    every_eval, every_ckpt = cfg.eval.every, cfg.checkpoint.every
    next_eval = (frames // every_eval + 1) * every_eval if cfg.eval.episodes > 0 else math.inf
    next_ckpt = (frames // every_ckpt + 1) * every_ckpt if every_ckpt > 0 else math.inf
    next_log = frames + cfg.logger.every
    window = []

    def this_segment() -> dict:
        wall = time.perf_counter() - start
        return {"from_frames": resumed_from, "to_frames": frames, "wall_time_s": round(wall, 3),
                "fps": round((frames - resumed_from) / wall, 2) if wall > 0 else None}

    def checkpoint() -> str:
        with _writing("a checkpoint", last_ckpt):
            path = save_checkpoint(
                run_dir,
                frames,
                {
                    "frames": frames,
                    "loss": loss.state_dict(),
                    "update": update.state_dict(),
                    "rng": torch.get_rng_state(),
                    "curve": curve,
                    "credit": credit,
                    "health": monitor.state_dict(),
                    "observation_stats": stats,
                    "segments": [*segments, this_segment()],
                    "config": OmegaConf.to_container(cfg, resolve=True),
                },
                buffer,
                keep=cfg.checkpoint.keep,
            )
        last_ckpt.update(path=str(path), frames=frames)
        return str(path)

    def emergency_checkpoint() -> tuple[str | None, bool]:
        """A checkpoint of the progress since the last one, if there is any; ``(path, written now)``."""
        if frames == last_ckpt["frames"] and (last_ckpt["path"] is not None or frames == 0):
            return last_ckpt["path"], False
        return checkpoint(), True

    def run_eval() -> None:
        returns = evaluate(eval_env, policy, cfg.eval.episodes, max_steps=max_steps)
        mean, std = mean_std(returns)
        curve.append((frames, mean, std))
        if logger is not None:
            with _writing("the logs", last_ckpt):
                logger.log_scalar("eval/return_mean", mean, step=frames)
                logger.log_scalar("eval/return_std", std, step=frames)

    def log_window() -> None:
        flags = monitor.check(window, frames) if cfg.health.enabled else {}
        if logger is not None:
            with _writing("the logs", last_ckpt):
                for key in window[-1].keys():
                    values = [w[key] for w in window if key in w.keys()]
                    logger.log_scalar(f"train/{key}", float(torch.stack(values).mean()), step=frames)
                for key, value in flags.items():
                    logger.log_scalar(key, value, step=frames)
                logger.log_scalar("train/fps", (frames - resumed_from) / (time.perf_counter() - start), step=frames)

    watch = WorkerWatch(getattr(collector, "procs", ()) if multi else ())
    batches = iter(collector)
    dead_workers = False
    with _StopSignals() as stop, (watch if multi else contextlib.nullcontext()):
        try:
            while frames < total:
                try:
                    with watch.blocking():
                        batch = next(batches)
                except StopIteration:
                    break
                except WorkerWatch.WorkerDied:
                    raise
                except Exception as err:  # noqa: BLE001 - the environment's own exceptions surface here
                    call = env_call(err)
                    if call is None and not multi:
                        raise
                    if multi:
                        watch.check()  # a worker that died with it is reported as such
                    path, now = emergency_checkpoint()
                    raise EnvCrashError(cfg.env.name, call or "a collector worker", err, frames, path, now) from err
                n = batch.numel()
                flat = batch.reshape(-1)
                stored = flat.select(*stored_keys, strict=False)
                bad = find_non_finite(stored)
                if bad is not None:
                    key, row, value = bad
                    raise NonFiniteDataError(cfg.env.name, key, value, frames + row + 1, last_ckpt["path"])
                monitor.observe_rewards(flat["next", "reward"])
                buffer.extend(stored)
                frames += n
                if frames > cfg.collector.init_random_frames and len(buffer) >= cfg.optim.batch_size:
                    anneal_priority_beta(buffer, cfg.replay.beta, cfg.replay.beta_end, frames / total)
                    credit += n * cfg.optim.utd_ratio
                    try:
                        while credit >= 1 and stop.signum is None:
                            watch.check()
                            window.append(update(buffer))
                            credit -= 1
                    except NonFiniteError as err:
                        err.frame, err.checkpoint = frames, last_ckpt["path"]
                        raise
                    if multi and stop.signum is None:
                        with watch.blocking():
                            collector.update_policy_weights_()
                if frames >= next_log and window:
                    log_window()
                    window.clear()
                    next_log = frames + cfg.logger.every
                if stop.signum is not None:
                    break
                if frames >= next_eval:
                    try:
                        run_eval()
                    except OutputError:
                        raise
                    except Exception as err:  # noqa: BLE001
                        call = env_call(err)
                        if call is None:
                            raise
                        path, now = emergency_checkpoint()
                        raise EnvCrashError(cfg.env.name, f"{call} (evaluation)", err, frames, path, now) from err
                    next_eval = (frames // every_eval + 1) * every_eval
                if frames >= next_ckpt:
                    checkpoint()
                    next_ckpt = (frames // every_ckpt + 1) * every_ckpt
                progress.update(frames, n, curve[-1][1] if curve else None)
                if stop.signum is not None:
                    break
        except WorkerWatch.WorkerDied as died:
            dead_workers = True
            path, now = emergency_checkpoint()
            raise WorkerDiedError(died.worker + 1, cfg.collector.num_workers, died.pid, died.exitcode, frames,
                                  path, now) from None
        finally:
            progress.close()
            if dead_workers or watch.dead is not None:
                for proc in getattr(collector, "procs", ()):
                    if proc.is_alive():
                        proc.kill()
            else:
                collector.shutdown()
        if stop.signum is not None:
            log.warning("received %s at frame %d: writing a final checkpoint", signal.Signals(stop.signum).name, frames)
            if last_ckpt["frames"] != frames or last_ckpt["path"] is None:
                checkpoint()
            raise TrainingInterrupted(stop.signum, frames, last_ckpt["path"])

        segment = this_segment()
        if cfg.eval.episodes > 0 and (not curve or curve[-1][0] != frames):
            run_eval()
        if cfg.checkpoint.final or every_ckpt > 0:
            checkpoint()
        final_returns = curve[-1] if curve else (frames, math.nan, math.nan)
        if frames > resumed_from or not segments:
            segments.append(segment)
        summary = {
            "frames": frames,
            **_segment_summary(segments),
            "eval_return_mean": final_returns[1],
            "eval_return_std": final_returns[2],
            "best_eval_return": max((c[1] for c in curve), default=math.nan),
            "resumed_from_frames": resumed_from,
            # every segment of the run: a resumed run adds one per resume
            "segments": segments,
            "seed": cfg.seed,
            # every seed the run derives from ``seed`` (the collector's is offset by the frames
            # it starts from, so a resumed run does not replay the first segment's episodes)
            "seeds": {"torch": cfg.seed, "env": cfg.seed, "eval_env": cfg.seed + 10_000,
                      "collector": cfg.seed + resumed_from, "replay": cfg.seed},
            "health_warnings": dict(monitor.counts),
            "loss": cfg.loss.name,
            "env": cfg.env.name,
        }
        with _writing("the learning curve", last_ckpt):
            _plot_curve(run_dir / "learning_curve.png", curve, f"{cfg.loss.name} on {cfg.env.name}")
        with _writing("summary.json", last_ckpt):
            _write_json(run_dir / "summary.json", summary)
    return summary
