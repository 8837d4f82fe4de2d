"""Typed schemas of every config group, with the range of every key.

Each dataclass is stored in Hydra's ``ConfigStore`` (see
:func:`cc_torchrl.configs.register_configs`); every YAML option under ``conf/`` starts from one of them and only
sets values, so a misspelt key or a wrong type fails when the config is composed.

Every field also carries its range (``ranged(default, Range(...))``, ``cc_torchrl.configs.ranges``);
OmegaConf does not run dataclass ``__post_init__`` on composition, so
:func:`~cc_torchrl.configs.validation.validate` checks the composed config against these
ranges, and then the keys that must agree with each other, before any work starts. The
``loss`` group's schemas live with their algorithms (:mod:`cc_torchrl.algorithms`); the choice
lists come from the library (:data:`cc_torchrl.data.REPLAY_KINDS`,
:data:`cc_torchrl.modules.ACTIVATIONS`, ...), not copies of it, imported when a value is checked
(:func:`~cc_torchrl.configs.ranges.imported`): defining the schemas imports no torch.

Noise scales in the ``loss`` group (``policy_noise``, ``noise_clip``, ``exploration_noise``)
are fractions of the action scale (half the range of each action dimension), as in the
papers; the pipeline converts them to action units once, when it builds the loss.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Optional

from omegaconf import MISSING

from cc_torchrl.configs.devices import device_problem
from cc_torchrl.configs.loss import LossConfig
from cc_torchrl.configs.ranges import (COUNT, FRACTION, MAX_SEED, NON_NEGATIVE, POSITIVE, Check, OneOf, Range,
                                      imported, ranged)

__all__ = [
    "LossConfig",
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
]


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


@dataclass
class NetworkConfig:
    #: hidden layer widths
    hidden_sizes: list[int] = ranged(
        check=Check(lambda v: len(v) > 0 and all(COUNT(n) for n in v), "a non-empty list of integers >= 1"),
        factory=lambda: [256, 256],
    )
    #: relu | tanh | elu | gelu | silu
    activation: str = ranged("relu", OneOf(imported("cc_torchrl.modules:ACTIVATIONS")))


@dataclass
class ReplayConfig:
    name: str = ranged("uniform", OneOf(imported("cc_torchrl.data:REPLAY_KINDS")))  #: uniform | prioritized
    size: int = ranged(1_000_000, COUNT)  #: capacity in transitions
    #: memory (LazyTensorStorage) | memmap
    storage: str = ranged("memory", OneOf(imported("cc_torchrl.data:STORAGE_KINDS")))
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
    #: sync (Collector) | multi_sync | async | ray
    name: str = ranged("sync", OneOf(imported("cc_torchrl.data:COLLECTOR_KINDS")))
    #: environment steps; null: env.default_frames
    total_frames: Optional[int] = ranged(None, Range(1, integer=True, optional=True))
    frames_per_batch: int = ranged(100, COUNT)  #: steps collected between two rounds of updates
    init_random_frames: int = ranged(1_000, Range(0, integer=True))  #: uniform random steps before learning
    num_workers: int = ranged(2, COUNT)  #: environment processes (multi_sync, async), Ray actors (ray)
    #: copies of the task each collector steps as one batch; optim.utd_ratio stays per collected frame
    num_envs: int = ranged(1, COUNT)
    #: how num_envs > 1 copies step: gymnasium's sync/async vector env, or TorchRL's serial/parallel env
    vectorization: str = ranged("sync", OneOf(imported("cc_torchrl.envs:VECTORIZATION")))
    #: updates between two pushes of the policy weights to the workers (multi_sync, async, ray)
    sync_every: int = ranged(1, COUNT)
    #: ray: the cluster to join (ray.init's address: auto, ray://<head>:10001); null: a local Ray instance
    ray_address: Optional[str] = ranged(
        None, Check(lambda v: v is None or (isinstance(v, str) and v.strip() != ""), "null or a Ray address"))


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
    #: film the first episode of each evaluation: videos/eval_frames_<N>.mp4, also handed to a TensorBoard or W&B
    #: logger (pip install 'cc_torchrl[video]'; MuJoCo tasks render headless with MUJOCO_GL=egl)
    video: bool = False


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
    device: str = ranged("auto", Check(lambda v: device_problem(v) is None, "auto, cpu or an existing device"))
    compile: bool = False  #: torch.compile the update step's losses (equal to eager; slower than eager on CPU for now)
    #: capture the update's passes in CUDA graphs on a CUDA device, checking for NaN and Inf on the device
    #: (fused Adam skips a faulty step; the run stops after that collector batch); on the CPU the same code runs
    #: uncaptured
    cudagraphs: bool = False
    resume: bool = False  #: continue from the latest checkpoint in the run directory


class _RegisteredLossSchemas(Mapping):
    """``loss.name -> schema`` of every registered algorithm, read from the registry when it is used (it grows
    with the registry): the algorithms' schemas extend :class:`~cc_torchrl.configs.loss.LossConfig`, so this
    module imports none of them."""

    @staticmethod
    def _registry() -> Mapping[str, type]:
        from cc_torchrl.algorithms import RegistryView

        return RegistryView("config")

    def __getitem__(self, name: str) -> type:
        return self._registry()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._registry())

    def __len__(self) -> int:
        return len(self._registry())


#: ``group -> {option schema name -> dataclass}``; every option is stored as ``base_<name>``.
GROUP_SCHEMAS: dict[str, Mapping[str, type]] = {
    "loss": _RegisteredLossSchemas(),  # the algorithms' loss schemas, read from the registry
    "env": {"env": EnvConfig},
    "network": {"network": NetworkConfig},
    "replay": {"replay": ReplayConfig},
    "target_updater": {"target_updater": TargetUpdaterConfig},
    "collector": {"collector": CollectorConfig},
    "optim": {"optim": OptimConfig},
    "logger": {"logger": LoggerConfig},
}
