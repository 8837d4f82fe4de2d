"""The training loop behind ``cc-train``: collect, store, update, evaluate, checkpoint, report."""

from __future__ import annotations

import functools
import importlib.util
import json
import logging
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from cc_torchrl.data import anneal_priority_beta, make_replay_buffer
from cc_torchrl.envs import make_env, observation_stats
from cc_torchrl.trainers.builders import build_loss, build_optimizers, build_policy, build_target_updater
from cc_torchrl.trainers.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from cc_torchrl.trainers.evaluation import evaluate, mean_std
from cc_torchrl.trainers.update import UpdateStep

__all__ = ["ConfigError", "train", "resolve_device", "total_frames_of"]

log = logging.getLogger("cc_torchrl")


class ConfigError(ValueError):
    """A configuration the pipeline cannot run; the message names the key and the value."""


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available, else the CPU; an unavailable device is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise ConfigError(f"device={name!r} is not a device ({err}).") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={name!r} is not available on this machine (no CUDA device).")
    return device


def total_frames_of(cfg: DictConfig) -> int:
    """``collector.total_frames``, or the environment's default budget when it is null."""
    total = cfg.collector.total_frames
    return int(cfg.env.default_frames if total is None else total)


def _check(cfg: DictConfig, total: int) -> None:
    collector = cfg.collector
    for key, value in (("collector.total_frames", total), ("collector.frames_per_batch", collector.frames_per_batch)):
        if value < 1:
            raise ConfigError(f"{key}={value!r} is not supported; expected an integer >= 1.")
    if collector.init_random_frames < 0:
        raise ConfigError(f"collector.init_random_frames={collector.init_random_frames!r}; expected >= 0.")
    if cfg.optim.batch_size < 1:
        raise ConfigError(f"optim.batch_size={cfg.optim.batch_size!r} is not supported; expected >= 1.")
    if not cfg.optim.utd_ratio > 0:
        raise ConfigError(f"optim.utd_ratio={cfg.optim.utd_ratio!r} is not supported; expected > 0.")
    if cfg.collector.name not in ("sync", "multi_sync"):
        raise ConfigError(f"collector.name={cfg.collector.name!r}; expected 'sync' or 'multi_sync'.")
    if cfg.logger.name not in ("csv", "tensorboard", "wandb", "none"):
        raise ConfigError(f"logger.name={cfg.logger.name!r}; expected csv, tensorboard, wandb or none.")
    _check_logger(cfg.logger.name)
    if cfg.eval.episodes > 0 and cfg.eval.every < 1:
        raise ConfigError(f"eval.every={cfg.eval.every!r} is not supported; expected >= 1 (or eval.episodes=0).")


_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def _check_logger(name: str) -> None:
    package = _LOGGER_PACKAGES.get(name)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ConfigError(f"logger={name} needs the {package} package: pip install 'cc_torchrl[{name}]'.")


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


class _Progress:
    """A tqdm bar on a terminal; plain periodic lines (about every 10%) elsewhere."""

    def __init__(self, total: int, initial: int) -> None:
        self.total = total
        self.interactive = sys.stderr.isatty()
        self.bar = tqdm(total=total, initial=initial, unit="frame", disable=not self.interactive, dynamic_ncols=True)
        self.next_line = initial + max(total // 10, 1)
        self.start, self.start_frames = time.perf_counter(), initial

    def update(self, frames: int, n: int, last_return: float | None) -> None:
        fps = (frames - self.start_frames) / max(time.perf_counter() - self.start, 1e-9)
        text = "n/a" if last_return is None else f"{last_return:.1f}"
        if self.interactive:
            self.bar.update(n)
            self.bar.set_postfix_str(f"fps {fps:.0f}  eval {text}", refresh=False)
        elif frames >= self.next_line or frames >= self.total:
            log.info("frames %d/%d  fps %.0f  last eval return %s", frames, self.total, fps, text)
            self.next_line += max(self.total // 10, 1)

    def close(self) -> None:
        self.bar.close()


def train(cfg: DictConfig, run_dir: str | Path) -> dict:
    """Train as ``cfg`` says, writing logs, checkpoints, the curve and ``summary.json`` to ``run_dir``.

    Returns:
        The summary (also written to ``run_dir/summary.json``).
    """
    from torchrl.collectors import Collector, MultiSyncCollector

    run_dir = Path(run_dir)
    total = total_frames_of(cfg)
    _check(cfg, total)
    device = resolve_device(cfg.device)
    resume_from = latest_checkpoint(run_dir) if cfg.resume else None
    if cfg.resume and resume_from is None:
        raise ConfigError(f"resume=true but {run_dir / 'checkpoints'} holds no checkpoint to resume from.")

    torch.manual_seed(cfg.seed)
    env_kwargs = dict(
        normalize_observations=cfg.env.normalize_observations,
        normalization_frames=cfg.env.normalization_frames,
        reward_scale=cfg.env.reward_scale,
        max_episode_steps=cfg.env.max_episode_steps,
    )
    state = None
    stats = None
    if resume_from is not None:
        state = torch.load(resume_from / "state.pt", weights_only=False)
        stats = state.get("observation_stats")
    env = make_env(cfg.env.name, seed=cfg.seed, observation_stats=stats, **env_kwargs)
    stats = observation_stats(env)
    eval_env = make_env(cfg.env.name, seed=cfg.seed + 10_000, observation_stats=stats, **env_kwargs)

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
    )

    # store what the loss reads (and the flags), not the policy's intermediate outputs
    stored_keys = {*loss.in_keys, ("next", "done"), ("next", "truncated")}
    frames, curve, resumed_from = 0, [], 0
    if state is not None:
        load_checkpoint(resume_from, buffer)
        loss.load_state_dict(state["loss"])
        update.load_state_dict(state["update"])
        torch.set_rng_state(state["rng"])
        frames = resumed_from = state["frames"]
        curve = [tuple(point) for point in state["curve"]]
        log.info("resuming from %s (%d frames)", resume_from, frames)

    logger = _make_logger(cfg, run_dir)
    max_steps = cfg.env.max_episode_steps or gym.spec(cfg.env.name).max_episode_steps or 1000
    fpb = cfg.collector.frames_per_batch
    remaining = max(total - frames, 0)
    collector_kwargs = dict(
        frames_per_batch=fpb,
        total_frames=math.ceil(remaining / fpb) * fpb if remaining else fpb,
        init_random_frames=max(cfg.collector.init_random_frames - frames, 0),
        device=device,
    )
    if cfg.collector.name == "multi_sync":
        factory = functools.partial(make_env, cfg.env.name, seed=cfg.seed, observation_stats=stats, **env_kwargs)
        collector = MultiSyncCollector([factory] * cfg.collector.num_workers, policy, **collector_kwargs)
    else:
        collector = Collector(env, policy, **collector_kwargs)
    collector.set_seed(cfg.seed + frames)

    start = time.perf_counter()
    progress = _Progress(total, frames)
    next_eval = (frames // cfg.eval.every + 1) * cfg.eval.every if cfg.eval.episodes > 0 else math.inf
    every_ckpt = cfg.checkpoint.every
    next_ckpt = (frames // every_ckpt + 1) * every_ckpt if every_ckpt > 0 else math.inf
    next_log = frames + cfg.logger.every
    credit, window = 0.0, []

    def checkpoint() -> None:
        save_checkpoint(
            run_dir,
            frames,
            {
                "frames": frames,
                "loss": loss.state_dict(),
                "update": update.state_dict(),
                "rng": torch.get_rng_state(),
                "curve": curve,
                "observation_stats": stats,
                "config": OmegaConf.to_container(cfg, resolve=True),
            },
            buffer,
            keep=cfg.checkpoint.keep,
        )

    def run_eval() -> None:
        returns = evaluate(eval_env, policy, cfg.eval.episodes, max_steps=max_steps)
        mean, std = mean_std(returns)
        curve.append((frames, mean, std))
        if logger is not None:
            logger.log_scalar("eval/return_mean", mean, step=frames)
            logger.log_scalar("eval/return_std", std, step=frames)

    try:
        for batch in collector:
            if frames >= total:
                break
            n = batch.numel()
            buffer.extend(batch.reshape(-1).select(*stored_keys, strict=False))
            frames += n
            if frames > cfg.collector.init_random_frames and len(buffer) >= cfg.optim.batch_size:
                anneal_priority_beta(buffer, cfg.replay.beta, cfg.replay.beta_end, frames / total)
                credit += n * cfg.optim.utd_ratio
                for _ in range(int(credit)):
                    window.append(update(buffer))
                credit -= int(credit)
                if cfg.collector.name == "multi_sync":
                    collector.update_policy_weights_()
            if frames >= next_log and window and logger is not None:
                for key in window[-1].keys():
                    values = [w[key] for w in window if key in w.keys()]
                    logger.log_scalar(f"train/{key}", float(torch.stack(values).mean()), step=frames)
                logger.log_scalar("train/fps", (frames - resumed_from) / (time.perf_counter() - start), step=frames)
                window.clear()
                next_log = frames + cfg.logger.every
            if frames >= next_eval:
                run_eval()
                next_eval += cfg.eval.every
            if frames >= next_ckpt:
                checkpoint()
                next_ckpt += every_ckpt
            progress.update(frames, n, curve[-1][1] if curve else None)
    finally:
        collector.shutdown()
        progress.close()

    wall = time.perf_counter() - start
    if cfg.eval.episodes > 0 and (not curve or curve[-1][0] != frames):
        run_eval()
    if every_ckpt > 0:
        checkpoint()
    final_returns = curve[-1] if curve else (frames, math.nan, math.nan)
    summary = {
        "frames": frames,
        "wall_time_s": round(wall, 3),
        "fps": round((frames - resumed_from) / wall, 2) if wall > 0 else None,
        "eval_return_mean": final_returns[1],
        "eval_return_std": final_returns[2],
        "best_eval_return": max((c[1] for c in curve), default=math.nan),
        "resumed_from_frames": resumed_from,
        "seed": cfg.seed,
        "loss": cfg.loss.name,
        "env": cfg.env.name,
    }
    _plot_curve(run_dir / "learning_curve.png", curve, f"{cfg.loss.name} on {cfg.env.name}")
    with open(run_dir / "summary.json", "w") as f:
        json.dump(summary, f, indent=2)
    return summary
