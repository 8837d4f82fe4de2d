"""Typed schemas of every config group.

Each dataclass is stored in Hydra's ``ConfigStore`` as ``base_<name>`` (see
:func:`register_configs`); every YAML option under ``conf/`` starts from one of them and only
sets values, so a misspelt key or a wrong type fails when the config is composed.

Noise scales in the ``loss`` group (``policy_noise``, ``noise_clip``, ``exploration_noise``)
are fractions of the action scale (half the range of each action dimension), as in the
papers; the pipeline converts them to action units once, when it builds the loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from omegaconf import MISSING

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
    "TrainConfig",
    "GROUP_SCHEMAS",
]


# -- loss -------------------------------------------------------------------------------------


@dataclass
class LossConfig:
    """Keys shared by every loss."""

    name: str = MISSING  #: which loss: ddpg | td3 | sac | sd3
    gamma: float = 0.99  #: discount factor, in [0, 1)
    loss_function: str = "l2"  #: critic distance: l2 | l1 | smooth_l1
    policy_delay: int = 1  #: critic updates per actor (and target) update
    exploration_noise: float = 0.1  #: Gaussian exploration std, fraction of the action scale


@dataclass
class DDPGLossConfig(LossConfig):
    name: str = "ddpg"
    delay_actor: bool = True  #: keep a target actor (the paper's DDPG)
    delay_value: bool = True  #: keep a target critic
    exploration: str = "gaussian"  #: gaussian | ou
    ou_theta: float = 0.15  #: OU mean reversion (exploration=ou)
    ou_sigma: float = 0.2  #: OU noise scale, fraction of the action scale (exploration=ou)


@dataclass
class TD3LossConfig(LossConfig):
    name: str = "td3"
    policy_delay: int = 2
    num_qvalue_nets: int = 2  #: critics in the ensemble
    policy_noise: float = 0.2  #: target smoothing std, fraction of the action scale
    noise_clip: float = 0.5  #: target smoothing clip, fraction of the action scale


@dataclass
class SACLossConfig(LossConfig):
    name: str = "sac"
    num_qvalue_nets: int = 2  #: critics in the ensemble
    alpha_init: float = 1.0  #: initial temperature, > 0
    min_alpha: Optional[float] = None  #: lower clamp of the temperature
    max_alpha: Optional[float] = None  #: upper clamp of the temperature
    fixed_alpha: bool = False  #: keep the temperature at alpha_init
    target_entropy: Any = "auto"  #: "auto" (-dim(A)) or a number


@dataclass
class SD3LossConfig(LossConfig):
    name: str = "sd3"
    num_samples: int = 50  #: K, candidate actions per target
    beta: Optional[float] = None  #: softmax inverse temperature; null: the paper's per-task table
    policy_noise: float = 0.2  #: candidate noise std, fraction of the action scale
    noise_clip: float = 0.5  #: candidate noise clip, fraction of the action scale
    importance_sampling: bool = False  #: divide the softmax weights by the noise density
    sequential: bool = False  #: the paper's schedule: pair 1 on one batch, then pair 2 on another


# -- the other groups ---------------------------------------------------------------------------


@dataclass
class EnvConfig:
    name: str = "Pendulum-v1"  #: any gymnasium id with a bounded continuous (Box) action space
    default_frames: int = 10_000  #: the budget used when collector.total_frames is null
    normalize_observations: bool = False  #: ObservationNorm with statistics from random steps
    normalization_frames: int = 1_000  #: random steps used to estimate those statistics
    reward_scale: float = 1.0  #: RewardScaling factor applied to every reward
    max_episode_steps: Optional[int] = None  #: time limit; null: the environment's own


@dataclass
class NetworkConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])  #: hidden layer widths
    activation: str = "relu"  #: relu | tanh | elu | gelu | silu


@dataclass
class ReplayConfig:
    name: str = "uniform"  #: uniform | prioritized
    size: int = 1_000_000  #: capacity in transitions
    storage: str = "memory"  #: memory (LazyTensorStorage) | memmap (LazyMemmapStorage)
    alpha: float = 0.6  #: prioritization exponent (prioritized)
    beta: float = 0.4  #: importance-weight exponent at the start (prioritized)
    beta_end: float = 1.0  #: importance-weight exponent at the end, annealed linearly (prioritized)
    eps: float = 1e-6  #: added to every priority (prioritized)


@dataclass
class TargetUpdaterConfig:
    name: str = "soft"  #: soft (Polyak) | hard (periodic copy)
    tau: float = 0.005  #: Polyak coefficient, in (0, 1] (soft)
    interval: int = 1000  #: target updates between two copies (hard)


@dataclass
class CollectorConfig:
    name: str = "sync"  #: sync (Collector) | multi_sync (MultiSyncCollector)
    total_frames: Optional[int] = None  #: environment steps; null: env.default_frames
    frames_per_batch: int = 100  #: steps collected between two rounds of updates
    init_random_frames: int = 1_000  #: uniform random steps before learning starts
    num_workers: int = 2  #: environment processes (multi_sync)


@dataclass
class OptimConfig:
    lr: float = 3e-4  #: Adam learning rate of every network unless set below
    actor_lr: Optional[float] = None  #: actor learning rate; null: lr
    critic_lr: Optional[float] = None  #: critic learning rate; null: lr
    alpha_lr: Optional[float] = None  #: SAC temperature learning rate; null: lr
    critic_weight_decay: float = 0.0  #: L2 weight decay of the critic (the DDPG paper: 1e-2)
    batch_size: int = 256  #: transitions per gradient step
    utd_ratio: float = 1.0  #: gradient steps per collected frame
    max_grad_norm: Optional[float] = None  #: gradient-norm clip; null: none


@dataclass
class LoggerConfig:
    name: str = "csv"  #: csv | tensorboard | wandb | none
    project: str = "cc_torchrl"  #: W&B project (wandb)
    mode: str = "offline"  #: W&B mode: offline | online (wandb)
    every: int = 1_000  #: frames between two logged rows of training metrics


@dataclass
class EvalConfig:
    every: int = 2_000  #: frames between evaluations
    episodes: int = 5  #: episodes per evaluation; 0 turns evaluation off


@dataclass
class CheckpointConfig:
    every: int = 5_000  #: frames between checkpoints; 0 turns checkpoints off
    keep: int = 2  #: checkpoints kept on disk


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
    seed: int = 0  #: seeds torch, the environments and the collector
    device: str = "auto"  #: auto | cpu | cuda | cuda:N
    compile: bool = False  #: torch.compile the update step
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


def register_configs() -> None:
    """Store every schema in Hydra's ``ConfigStore`` (``base_config`` and ``<group>/base_<name>``)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=TrainConfig)
    for group, schemas in GROUP_SCHEMAS.items():
        for name, schema in schemas.items():
            cs.store(group=group, name=f"base_{name}", node=schema)
