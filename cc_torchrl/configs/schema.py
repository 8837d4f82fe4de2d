"""Typed schemas of every config group, with the range of every key.

Each dataclass is stored in Hydra's ``ConfigStore`` (see
:func:`cc_torchrl.configs.register_configs`); every YAML option under ``conf/`` starts from one of them and only
sets values, so a misspelt key or a wrong type fails when the config is composed.

Every field also carries its range (``ranged(default, Range(...))``); OmegaConf does not run
dataclass ``__post_init__`` on composition, so :func:`validate` checks the composed config
against these ranges, and then the keys that must agree with each other, before any work starts.

Noise scales in the ``loss`` group (``policy_noise``, ``noise_clip``, ``exploration_noise``)
are fractions of the action scale (half the range of each action dimension), as in the
papers; the pipeline converts them to action units once, when it builds the loss.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Optional

from omegaconf import MISSING, DictConfig, OmegaConf

__all__ = [
    "LossConfig",
    "DDPGLossConfig",
    "TD3LossConfig",
    "SACLossConfig",
    "SD3LossConfig",
    "EnvConfig",
    "NetworkConfig",
    "ReplayConfig",
    "TargetUpdaterConfig",
    "CollectorConfig",
    "OptimConfig",
    "LoggerConfig",
    "EvalConfig",
    "CheckpointConfig",
    "HealthConfig",
    "TrainConfig",
    "GROUP_SCHEMAS",
    "ConfigError",
    "Range",
    "OneOf",
    "Check",
    "ranged",
    "validate",
    "resolve_device",
]


class ConfigError(ValueError):
    """A configuration the pipeline cannot run; the message names the key, the value and what was expected."""


# -- ranges -----------------------------------------------------------------------------------


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Range:
    """A numeric range; every value must be finite (``nan`` and ``inf`` are out of every range).

    Args:
        low: smallest allowed value; ``None`` for no lower bound.
        high: largest allowed value; ``None`` for no upper bound.
        low_open: exclude ``low`` itself.
        high_open: exclude ``high`` itself.
        integer: only integers.
        optional: also accept ``null`` (``None``).

    Examples:
        >>> Range(0, 1, high_open=True)(0.99), Range(0, 1, high_open=True)(1.0)
        (True, False)
        >>> Range(0, 1, high_open=True).describe()
        'a number in [0, 1)'
        >>> Range(1, integer=True, optional=True).describe()
        'null or an integer >= 1'
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    optional: bool = False

    def __call__(self, value: Any) -> bool:
        if value is None:
            return self.optional
        if not _is_number(value) or not math.isfinite(value) or (self.integer and not isinstance(value, int)):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (self.high is not None and (value >= self.high if self.high_open else value > self.high))

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        if self.low is not None and self.high is not None:
            text = f"{kind} in {'(' if self.low_open else '['}{self.low}, {self.high}{')' if self.high_open else ']'}"
        elif self.low is not None:
            text = f"{kind} {'>' if self.low_open else '>='} {self.low}"
        elif self.high is not None:
            text = f"{kind} {'<' if self.high_open else '<='} {self.high}"
        else:
            text = f"a finite {kind.split()[-1]}"
        return f"null or {text}" if self.optional else text


@dataclass(frozen=True)
class OneOf:
    """One of a fixed set of values.

    Args:
        options: the allowed values.

    Examples:
        >>> OneOf(("l2", "l1"))("l1"), OneOf(("l2", "l1")).describe()
        (True, "one of 'l2', 'l1'")
    """

    options: tuple

    def __call__(self, value: Any) -> bool:
        return value in self.options

    def describe(self) -> str:
        return "one of " + ", ".join(repr(o) for o in self.options)


@dataclass(frozen=True)
class Check:
    """Any predicate with the text that says what it expects.

    Args:
        predicate: ``value -> bool``; a ``TypeError`` or ``ValueError`` it raises counts as ``False``.
        text: what an accepted value is, for the error message ("expected <text>").

    Examples:
        >>> positive_sizes = Check(lambda v: len(v) > 0 and all(n >= 1 for n in v), "a non-empty list of integers >= 1")
        >>> positive_sizes([256, 256]), positive_sizes([256, 0])
        (True, False)
    """

    predicate: Callable[[Any], bool]
    text: str

    def __call__(self, value: Any) -> bool:
        try:
            return bool(self.predicate(value))
        except (TypeError, ValueError):
            return False

    def describe(self) -> str:
        return self.text


def ranged(default: Any = MISSING, check: Range | OneOf | Check | None = None, *, factory: Callable | None = None):
    """A dataclass field with its range, read back by :func:`validate`.

    Args:
        default: the field's default.
        check: the range (:class:`Range`, :class:`OneOf` or :class:`Check`).

    Keyword Args:
        factory: a default factory instead of ``default`` (lists).

    Examples:
        >>> @dataclass
        ... class Example:
        ...     tau: float = ranged(0.005, Range(0, 1, low_open=True))
        >>> dataclasses.fields(Example)[0].metadata["check"].describe()
        'a number in (0, 1]'
    """
    metadata = {"check": check}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


POSITIVE = Range(0, low_open=True)
NON_NEGATIVE = Range(0)
COUNT = Range(1, integer=True)  # an integer >= 1
FRACTION = Range(0, 1)  # [0, 1]
#: the largest seed: the evaluation environment's (seed + 10,000) and the collector's (seed + frames)
#: must stay within what every generator takes (numpy's legacy seeds are below 2**32)
MAX_SEED = 2**31 - 1
ENTROPY = Check(lambda v: v == "auto" or (_is_number(v) and math.isfinite(v)), "'auto' or a finite number")


# -- loss -------------------------------------------------------------------------------------


@dataclass
class LossConfig:
    """Keys shared by every loss."""

    name: str = ranged(MISSING, OneOf(("ddpg", "td3", "sac", "sd3")))  #: which loss: ddpg | td3 | sac | sd3
    gamma: float = ranged(0.99, Range(0, 1, high_open=True))  #: discount factor, in [0, 1)
    loss_function: str = ranged("l2", OneOf(("l2", "l1", "smooth_l1")))  #: critic distance: l2 | l1 | smooth_l1
    policy_delay: int = ranged(1, COUNT)  #: critic updates per actor (and target) update
    exploration_noise: float = ranged(0.1, NON_NEGATIVE)  #: Gaussian exploration std, fraction of the action scale


@dataclass
class DDPGLossConfig(LossConfig):
    name: str = "ddpg"
    delay_actor: bool = True  #: keep a target actor (the paper's DDPG)
    delay_value: bool = True  #: keep a target critic
    exploration: str = ranged("gaussian", OneOf(("gaussian", "ou")))  #: gaussian | ou
    ou_theta: float = ranged(0.15, NON_NEGATIVE)  #: OU mean reversion (exploration=ou)
    ou_sigma: float = ranged(0.2, NON_NEGATIVE)  #: OU noise scale, fraction of the action scale (exploration=ou)


@dataclass
class TD3LossConfig(LossConfig):
    name: str = "td3"
    policy_delay: int = 2
    num_qvalue_nets: int = ranged(2, COUNT)  #: critics in the ensemble
    policy_noise: float = ranged(0.2, NON_NEGATIVE)  #: target smoothing std, fraction of the action scale
    noise_clip: float = ranged(0.5, NON_NEGATIVE)  #: target smoothing clip, fraction of the action scale


@dataclass
class SACLossConfig(LossConfig):
    name: str = "sac"
    num_qvalue_nets: int = ranged(2, COUNT)  #: critics in the ensemble
    alpha_init: float = ranged(1.0, POSITIVE)  #: initial temperature, > 0
    min_alpha: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: lower temperature clamp
    max_alpha: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: upper temperature clamp
    fixed_alpha: bool = False  #: keep the temperature at alpha_init
    target_entropy: Any = ranged("auto", ENTROPY)  #: "auto" (-dim(A)) or a number


@dataclass
class SD3LossConfig(LossConfig):
    name: str = "sd3"
    num_samples: int = ranged(50, COUNT)  #: K, candidate actions per target
    #: softmax inverse temperature; null: the paper's per-task table
    beta: Optional[float] = ranged(None, Range(0, optional=True))
    policy_noise: float = ranged(0.2, NON_NEGATIVE)  #: candidate noise std, fraction of the action scale
    noise_clip: float = ranged(0.5, NON_NEGATIVE)  #: candidate noise clip, fraction of the action scale
    importance_sampling: bool = False  #: divide the softmax weights by the noise density
    sequential: bool = False  #: the paper's schedule: pair 1 on one batch, then pair 2 on another


# -- the other groups ---------------------------------------------------------------------------


@dataclass
class EnvConfig:
    #: any gymnasium id (or ``module:id``) with a bounded continuous (Box) action space
    name: str = ranged("Pendulum-v1", Check(lambda v: isinstance(v, str) and v.strip() != "", "a gymnasium id"))
    default_frames: int = ranged(10_000, COUNT)  #: the budget used when collector.total_frames is null
    normalize_observations: bool = False  #: ObservationNorm with statistics from random steps
    #: random steps used to estimate those statistics (two at least: a standard deviation needs two)
    normalization_frames: int = ranged(1_000, Range(2, integer=True))
    reward_scale: float = ranged(1.0, POSITIVE)  #: RewardScaling factor applied to every reward
    max_episode_steps: Optional[int] = ranged(None, Range(1, integer=True, optional=True))  #: null: the env's own


_ACTIVATIONS = ("relu", "tanh", "elu", "gelu", "silu")


@dataclass
class NetworkConfig:
    #: hidden layer widths
    hidden_sizes: list[int] = ranged(
        check=Check(lambda v: len(v) > 0 and all(COUNT(n) for n in v), "a non-empty list of integers >= 1"),
        factory=lambda: [256, 256],
    )
    activation: str = ranged("relu", OneOf(_ACTIVATIONS))  #: relu | tanh | elu | gelu | silu


@dataclass
class ReplayConfig:
    name: str = ranged("uniform", OneOf(("uniform", "prioritized")))  #: uniform | prioritized
    size: int = ranged(1_000_000, COUNT)  #: capacity in transitions
    storage: str = ranged("memory", OneOf(("memory", "memmap")))  #: memory (LazyTensorStorage) | memmap
    alpha: float = ranged(0.6, NON_NEGATIVE)  #: prioritization exponent (prioritized)
    beta: float = ranged(0.4, FRACTION)  #: importance-weight exponent at the start (prioritized)
    beta_end: float = ranged(1.0, FRACTION)  #: importance-weight exponent at the end, annealed linearly
    eps: float = ranged(1e-6, POSITIVE)  #: added to every priority (prioritized)


@dataclass
class TargetUpdaterConfig:
    name: str = ranged("soft", OneOf(("soft", "hard")))  #: soft (Polyak) | hard (periodic copy)
    tau: float = ranged(0.005, Range(0, 1, low_open=True))  #: Polyak coefficient, in (0, 1] (soft)
    interval: int = ranged(1000, COUNT)  #: target updates between two copies (hard)


@dataclass
class CollectorConfig:
    name: str = ranged("sync", OneOf(("sync", "multi_sync")))  #: sync (Collector) | multi_sync
    #: environment steps; null: env.default_frames
    total_frames: Optional[int] = ranged(None, Range(1, integer=True, optional=True))
    frames_per_batch: int = ranged(100, COUNT)  #: steps collected between two rounds of updates
    init_random_frames: int = ranged(1_000, Range(0, integer=True))  #: uniform random steps before learning
    num_workers: int = ranged(2, COUNT)  #: environment processes (multi_sync)


@dataclass
class OptimConfig:
    lr: float = ranged(3e-4, POSITIVE)  #: Adam learning rate of every network unless set below
    actor_lr: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: null: lr
    critic_lr: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: null: lr
    alpha_lr: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: SAC temperature; null: lr
    critic_weight_decay: float = ranged(0.0, NON_NEGATIVE)  #: L2 weight decay of the critic (DDPG paper: 1e-2)
    batch_size: int = ranged(256, COUNT)  #: transitions per gradient step
    utd_ratio: float = ranged(1.0, POSITIVE)  #: gradient steps per collected frame
    max_grad_norm: Optional[float] = ranged(None, Range(0, low_open=True, optional=True))  #: null: no clipping


@dataclass
class LoggerConfig:
    name: str = ranged("csv", OneOf(("csv", "tensorboard", "wandb", "none")))  #: csv | tensorboard | wandb | none
    project: str = "cc_torchrl"  #: W&B project (wandb)
    mode: str = ranged("offline", OneOf(("offline", "online")))  #: W&B mode: offline | online (wandb)
    every: int = ranged(1_000, COUNT)  #: frames between two logged rows of training metrics (and health checks)


@dataclass
class EvalConfig:
    every: int = ranged(2_000, COUNT)  #: frames between evaluations, >= collector.frames_per_batch
    episodes: int = ranged(5, Range(0, integer=True))  #: episodes per evaluation; 0 turns evaluation off


@dataclass
class CheckpointConfig:
    #: frames between checkpoints (>= collector.frames_per_batch); 0 turns periodic checkpoints off (the
    #: final one stays, see ``final``)
    every: int = ranged(5_000, Range(0, integer=True))
    keep: int = ranged(2, COUNT)  #: checkpoints kept on disk
    final: bool = True  #: write a checkpoint when the run ends (so that it can be extended); false: none


@dataclass
class HealthConfig:
    """Thresholds of the training-health warnings (:mod:`cc_torchrl.trainers.health`)."""

    enabled: bool = True  #: check the loss diagnostics at every logger.every frames
    #: warn when |Q| > q_margin * (max |r| seen) / (1 - gamma)
    q_margin: float = ranged(2.0, Range(1))
    #: warn when the twin critics' mean gap exceeds this fraction of max(|Q|, max |r|)
    gap_ratio: float = ranged(0.5, POSITIVE)
    #: SAC: warn when the entropy falls this many nats per action dimension below the target
    entropy_margin: float = ranged(4.0, POSITIVE)
    #: warn when the mean TD error exceeds this factor times its smallest value so far (and max |r|)
    td_growth: float = ranged(10.0, Range(1, low_open=True))
    repeat_every: int = ranged(10_000, COUNT)  #: frames between two repeats of the same warning


@dataclass
class TrainConfig:
    """The top level: one field per group plus the run-wide keys."""

    loss: Any = MISSING
    env: EnvConfig = MISSING
    network: NetworkConfig = MISSING
    replay: ReplayConfig = MISSING
    target_updater: TargetUpdaterConfig = MISSING
    collector: CollectorConfig = MISSING
    optim: OptimConfig = MISSING
    logger: LoggerConfig = MISSING
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    #: seeds torch, the environments, the collector and the prioritized sampler
    seed: int = ranged(0, Range(0, MAX_SEED, integer=True))
    #: auto | cpu | cuda | cuda:N (must exist on this machine)
    device: str = ranged("auto", Check(lambda v: _device_problem(v) is None, "auto, cpu or an existing device"))
    compile: bool = False  #: torch.compile the update step's losses (equal to eager; slower than eager on CPU for now)
    resume: bool = False  #: continue from the latest checkpoint in the run directory


#: ``group -> {option schema name -> dataclass}``; every option is stored as ``base_<name>``.
GROUP_SCHEMAS: dict[str, dict[str, type]] = {
    "loss": {"ddpg": DDPGLossConfig, "td3": TD3LossConfig, "sac": SACLossConfig, "sd3": SD3LossConfig},
    "env": {"env": EnvConfig},
    "network": {"network": NetworkConfig},
    "replay": {"replay": ReplayConfig},
    "target_updater": {"target_updater": TargetUpdaterConfig},
    "collector": {"collector": CollectorConfig},
    "optim": {"optim": OptimConfig},
    "logger": {"logger": LoggerConfig},
}


# -- devices ----------------------------------------------------------------------------------


def _device_problem(name: Any) -> str | None:
    """Why ``name`` is not a usable device on this machine, or ``None`` when it is."""
    import torch

    if name == "auto":
        return None
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        return "not a device name"
    if device.type == "cpu":
        return None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            return "no CUDA device on this machine"
        if device.index is not None and device.index >= count:
            return f"this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
        return None
    if device.type == "mps":
        return None if torch.backends.mps.is_available() else "no MPS device on this machine"
    return f"cc_torchrl runs on cpu or cuda, not {device.type}"


def resolve_device(name: str):
    """The ``torch.device`` for ``device=name``: ``auto`` picks CUDA when available, else the CPU.

    Raises:
        ConfigError: the device does not exist on this machine.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
        >>> resolve_device("tpu")
        Traceback (most recent call last):
        ...
        cc_torchrl.configs.schema.ConfigError: device='tpu' is not supported (not a device name); expected ...
    """
    import torch

    problem = _device_problem(name)
    if problem is not None:
        raise ConfigError(f"device={name!r} is not supported ({problem}); expected auto, cpu or an existing device.")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# -- validation -------------------------------------------------------------------------------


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
    composed = OmegaConf.get_type(cfg.loss)
    if dataclasses.is_dataclass(composed) and composed is not GROUP_SCHEMAS["loss"].get(cfg.loss.name):
        return (
            f"loss.name={cfg.loss.name!r} does not match the composed loss group ({composed.__name__}); "
            f"expected the composed loss's own name (choose a loss with loss={cfg.loss.name}, not loss.name)"
        )
    rules: list[tuple[bool, str]] = [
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
            c.name == "multi_sync" and fpb % c.num_workers != 0,
            f"collector.frames_per_batch={fpb} does not split over collector.num_workers={c.num_workers}; "
            f"expected a multiple of {c.num_workers}",
        ),
    ]
    if cfg.loss.name == "sac":
        low, high, init = cfg.loss.min_alpha, cfg.loss.max_alpha, cfg.loss.alpha_init
        rules += [
            (
                low is not None and high is not None and low > high,
                f"loss.min_alpha={low} is above loss.max_alpha={high}; expected min_alpha <= max_alpha",
            ),
            (
                (low is not None and init < low) or (high is not None and init > high),
                f"loss.alpha_init={init} is outside [loss.min_alpha, loss.max_alpha] = "
                f"[{'null' if low is None else low}, {'null' if high is None else high}]; "
                "expected an initial temperature inside the clamp",
            ),
        ]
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
        cc_torchrl.configs.schema.ConfigError: target_updater.tau=0.0 is not supported; expected a number in (0, 1].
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
