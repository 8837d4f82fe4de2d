"""Validation of a composed config: every key against its range, then the keys that must agree.

One place for each check: the ranges are the schemas' (``cc_torchrl.configs.schema``, the
algorithms' loss schemas), the rules that tie keys together are here, and an algorithm's own
rules are its spec's (:attr:`~cc_torchrl.algorithms.spec.AlgorithmSpec.rules`).
"""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import Any

from omegaconf import DictConfig, OmegaConf

from cc_torchrl.configs.devices import resolve_device
from cc_torchrl.configs.errors import ConfigError
from cc_torchrl.configs.schema import GROUP_SCHEMAS, TrainConfig

__all__ = ["validate", "check_with_env"]


def _checks(schema: type) -> dict[str, Any]:
    """``field -> check`` for a schema, a subclass inheriting the ranges of the fields it overrides."""
    checks: dict[str, Any] = {}
    for klass in reversed(schema.__mro__):
        if dataclasses.is_dataclass(klass):
            for f in dataclasses.fields(klass):
                if f.metadata.get("check") is not None:
                    checks[f.name] = f.metadata["check"]
    return checks


def _schema_of(cfg: DictConfig, group: str) -> type | None:
    node = cfg.get(group)
    if not isinstance(node, DictConfig):
        return None
    schema = OmegaConf.get_type(node)
    if dataclasses.is_dataclass(schema):
        return schema
    if group == "loss":
        return GROUP_SCHEMAS["loss"].get(node.get("name"))
    options = GROUP_SCHEMAS.get(group) or {}
    return next(iter(options.values()), None) if len(options) == 1 else None


def _total_key(cfg: DictConfig) -> tuple[str, int]:
    total = cfg.collector.total_frames
    return ("env.default_frames", cfg.env.default_frames) if total is None else ("collector.total_frames", total)


def _consistency(cfg: DictConfig) -> str | None:
    """The first pair of keys that cannot hold together, as a message, or ``None``."""
    total_key, total = _total_key(cfg)
    c, o = cfg.collector, cfg.optim
    fpb = c.frames_per_batch
    workers = c.num_workers if c.name == "multi_sync" else 1  # the collectors that each step num_envs copies
    splits = " x ".join([*([f"collector.num_envs={c.num_envs}"] if c.num_envs > 1 else []),
                         *([f"collector.num_workers={c.num_workers}"] if workers > 1 else [])])
    splits += " environment copies" if c.num_envs > 1 else ""
    composed = OmegaConf.get_type(cfg.loss)
    if dataclasses.is_dataclass(composed) and composed is not GROUP_SCHEMAS["loss"].get(cfg.loss.name):
        return (
            f"loss.name={cfg.loss.name!r} does not match the composed loss group ({composed.__name__}); "
            f"expected the composed loss's own name (choose a loss with loss={cfg.loss.name}, not loss.name)"
        )
    ray_address = c.get("ray_address")
    rules: list[tuple[bool, str]] = [
        (
            c.name == "ray" and importlib.util.find_spec("ray") is None,
            "collector.name='ray' needs Ray, which is not installed; expected pip install \"cc_torchrl[ray]\" "
            "(or collector=sync, multi_sync or async)",
        ),
        (
            ray_address is not None and c.name != "ray",
            f"collector.ray_address={ray_address!r} is read by collector=ray only, not collector={c.name}; "
            "expected collector=ray, or collector.ray_address=null",
        ),
        (
            fpb > total,
            f"collector.frames_per_batch={fpb} is larger than {total_key}={total}; expected at most {total}",
        ),
        (
            total % fpb != 0,
            f"{total_key}={total} is not a whole number of batches of collector.frames_per_batch={fpb}; expected a "
            f"multiple of {fpb} (such as {max(total // fpb, 1) * fpb} or {(total // fpb + 1) * fpb})",
        ),
        (
            c.init_random_frames >= total,
            f"collector.init_random_frames={c.init_random_frames} leaves no frame to learn from with "
            f"{total_key}={total}; expected fewer than {total}",
        ),
        (
            o.batch_size > total,
            f"optim.batch_size={o.batch_size} is larger than {total_key}={total}, so no batch is ever sampled; "
            f"expected at most {total}",
        ),
        (
            o.batch_size > cfg.replay.size,
            f"optim.batch_size={o.batch_size} is larger than replay.size={cfg.replay.size}, so no batch is ever "
            f"sampled; expected at most {cfg.replay.size}",
        ),
        (
            cfg.eval.episodes > 0 and cfg.eval.every < fpb,
            f"eval.every={cfg.eval.every} is shorter than collector.frames_per_batch={fpb} (evaluations run "
            f"between batches); expected at least {fpb}, or eval.episodes=0",
        ),
        (
            0 < cfg.checkpoint.every < fpb,
            f"checkpoint.every={cfg.checkpoint.every} is shorter than collector.frames_per_batch={fpb} "
            f"(checkpoints are written between batches); expected at least {fpb}, or 0 to turn them off",
        ),
        (
            fpb % (c.num_envs * workers) != 0,
            f"collector.frames_per_batch={fpb} does not split over {splits}; expected a multiple of "
            f"{c.num_envs * workers}",
        ),
    ]
    n_step = cfg.loss.get("n_step", 1)
    steps = fpb // (c.num_envs * workers)  # time steps of one copy in a batch
    rules += [
        (
            n_step > 1 and cfg.loss.gamma == 0,
            f"loss.n_step={n_step} with loss.gamma=0 discounts every reward after the first away; expected "
            "loss.gamma > 0, or loss.n_step=1",
        ),
        (
            n_step > steps,
            f"loss.n_step={n_step} is longer than the {steps} steps each environment copy takes in a batch "
            f"(collector.frames_per_batch={fpb}"
            + (f" over {c.num_envs * workers} copies" if steps != fpb else "")
            + f"; n-step windows stay within a batch); expected at most {steps}",
        ),
    ]
    from cc_torchrl.algorithms import ALGORITHMS  # the registry, read when a config is checked

    if cfg.loss.name in ALGORITHMS:
        rules += ALGORITHMS[cfg.loss.name].rules(cfg)  # what holds for this algorithm only
    return next((message for broken, message in rules if broken), None)


def validate(cfg: DictConfig) -> None:
    """Check every key of a composed config against its range, then the keys that must agree.

    Runs before any work; the first problem raises.

    Raises:
        ConfigError: one line naming the key, the value and what was expected.

    Examples:
        >>> from cc_torchrl.configs import register_configs
        >>> from hydra import compose, initialize_config_module
        >>> register_configs()
        >>> with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        ...     cfg = compose("config", overrides=["target_updater.tau=0"])
        >>> validate(cfg)
        Traceback (most recent call last):
        ...
        cc_torchrl.configs.errors.ConfigError: target_updater.tau=0.0 is not supported; expected a number in (0, 1].
    """
    resolve_device(cfg.get("device", "auto"))  # first, for the reason the device is missing
    for f in dataclasses.fields(TrainConfig):
        node = cfg.get(f.name)
        if isinstance(node, DictConfig):
            schema = _schema_of(cfg, f.name)
            checks = _checks(schema) if schema is not None else {}
            items = [(f"{f.name}.{key}", key, node) for key in checks]
        else:
            checks = _checks(TrainConfig)
            items = [(f.name, f.name, cfg)] if f.name in checks else []
        for path, key, parent in items:
            value = parent.get(key)
            if isinstance(value, (DictConfig,)) or OmegaConf.is_list(value):
                value = OmegaConf.to_container(value)
            if not checks[key](value):
                raise ConfigError(f"{path}={value!r} is not supported; expected {checks[key].describe()}.")
    message = _consistency(cfg)
    if message is not None:
        raise ConfigError(message + ".")


def check_with_env(cfg: DictConfig, env) -> None:
    """The rules that need the environment (an algorithm's ``env_rules``), once it is made.

    Raises:
        ConfigError: one line naming the key, the value and what was expected.
    """
    from cc_torchrl.algorithms import ALGORITHMS

    algorithm = ALGORITHMS.get(cfg.loss.name)
    for broken, message in algorithm.env_rules(cfg, env) if algorithm is not None else []:
        if broken:
            raise ConfigError(message + ".")
