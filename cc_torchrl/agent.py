"""A trained agent: load a run's checkpoint, act with it, roll it out, export it.

:func:`load_agent` reads a checkpoint that ``cc-train`` wrote -- verified against its manifest, as
``resume=true`` verifies it, and read with ``weights_only=True``, so that no code is unpickled --
and rebuilds the run's acting policy from the run's own config, with the builders ``cc-train``
uses (:func:`~cc_torchrl.trainers.build_loss`, :func:`~cc_torchrl.trainers.build_policy`).

The :class:`Agent` acts deterministically (exploration noise off, SAC with the tanh of its mean:
the policy ``cc-train`` evaluates) and normalizes observations itself, with the statistics it was
trained with: its policy, :meth:`Agent.act` and the exported program all take the task's own
observations, and :meth:`Agent.make_env` builds the run's environment without the normalization
(every other transform of the run stays: the step limit, the reward scale).

Examples:
    A tiny run, then its agent:

    >>> import tempfile
    >>> from hydra import compose, initialize_config_module
    >>> from cc_torchrl.trainers import train
    >>> run_dir = tempfile.mkdtemp()
    >>> with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
    ...     cfg = compose("config", overrides=["loss=td3", "collector.total_frames=100",
    ...                   "collector.frames_per_batch=50", "collector.init_random_frames=50",
    ...                   "optim.batch_size=16", "network.hidden_sizes=[8]", "eval.every=50",
    ...                   "eval.episodes=1", "env.max_episode_steps=10", "checkpoint.every=50",
    ...                   "logger=none"])
    >>> _ = train(cfg, run_dir)
    >>> agent = load_agent(run_dir)
    >>> agent.frames, agent.config.loss.name
    (100, 'td3')
    >>> env = agent.make_env()
    >>> agent.act(env.reset()["observation"]).shape
    torch.Size([1])
    >>> rollout = env.rollout(10, agent.policy)
    >>> rollout["next", "reward"].shape
    torch.Size([10, 1])
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, set_exploration_type

from cc_torchrl._words import one_line
from cc_torchrl.trainers.checkpoint import (CHECKPOINT_DIR, CheckpointDamaged, best_checkpoint, intact_checkpoint,
                                            read_manifest, read_state, verify_checkpoint)

__all__ = ["load_agent", "Agent", "AgentError", "DeterministicPolicy", "PolicyProgram", "resolve_checkpoint"]

log = logging.getLogger("cc_torchrl")

#: the keyword arguments of :func:`~cc_torchrl.envs.make_env` that :meth:`Agent.make_env` passes on
ENV_OVERRIDES = ("seed", "device", "max_episode_steps", "reward_scale", "num_envs", "vectorization", "render_mode",
                 "track_episode_starts")


class AgentError(ValueError):
    """A run directory, checkpoint or input an agent cannot be loaded from or act on; the message, one line,
    names the value and what was expected."""


# -- which checkpoint ------------------------------------------------------------------------------


def resolve_checkpoint(run_dir: str | Path, checkpoint: str | Path = "last") -> Path:
    """The checkpoint folder ``checkpoint`` names in ``run_dir``, verified against its manifest.

    ``"last"``: the newest intact checkpoint (a damaged newer one is named in a warning, and skipped, as
    ``resume=true`` skips it); ``"best"``: ``checkpoints/best/``, the best evaluation's; anything else:
    a checkpoint folder (as given, or relative to ``run_dir``).

    Raises:
        AgentError: no such run directory or checkpoint, a damaged checkpoint, ``"best"`` where no
            evaluation ran.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise AgentError(f"run_dir={str(run_dir)!r} is not a directory; expected the directory of a cc-train run "
                         "(its hydra.run.dir, holding checkpoints/).")
    root = run_dir / CHECKPOINT_DIR
    name = str(checkpoint)
    if name == "last":
        path, skipped = intact_checkpoint(run_dir)
        for bad, reason in skipped:
            older = f"using the older {path.name}" if path is not None else "no older checkpoint is intact"
            log.warning("checkpoint %s is damaged (%s): %s", bad, reason, older)
        if path is None:
            if skipped:
                bad, reason = skipped[0]
                raise AgentError(f"checkpoint='last': no checkpoint in {root} is intact (the newest, {bad.name}: "
                                 f"{reason}); expected a checkpoint that matches its manifest.")
            raise AgentError(f"run_dir={str(run_dir)!r} holds no checkpoint (nothing in {root}); expected the "
                             "directory of a cc-train run that wrote one (checkpoint.final=true, the default).")
        return path
    if name == "best":
        path = best_checkpoint(run_dir)
        if path is None:
            raise AgentError(f"checkpoint='best' but {run_dir} has no best checkpoint ({root / 'best'} is missing: no "
                             "evaluation ran, eval.episodes=0); expected a run that evaluated, or checkpoint='last'.")
    else:
        path = Path(checkpoint)
        if not path.is_absolute() and not path.exists() and (run_dir / path).exists():
            path = run_dir / path
        if not path.is_dir():
            raise AgentError(f"checkpoint={name!r} is not a checkpoint folder ({path} is not a directory); expected "
                             f"'last', 'best' or a folder such as {root / 'frames_000000010000'}.")
    try:
        verify_checkpoint(path)
    except CheckpointDamaged as err:
        raise AgentError(f"checkpoint={name!r} ({path}) is damaged: {err}; expected a checkpoint that matches its "
                         "manifest (checkpoint='last' falls back to the newest intact one).") from None
    return path


# -- the policy ------------------------------------------------------------------------------------


class DeterministicPolicy(TensorDictModuleBase):
    """A run's acting policy, run deterministically, normalizing the observation as the run did.

    It reads ``observation`` (the task's own), normalizes it with ``loc`` and ``scale`` (the run's
    :class:`~torchrl.envs.ObservationNorm` statistics: ``(obs - loc) / scale``, TorchRL's arithmetic),
    runs ``policy`` on it under ``ExplorationType.DETERMINISTIC`` in a tensordict of its own, and writes
    only ``action``: the rollout keeps the task's observations.

    Args:
        policy: the acting policy ``cc-train`` builds (:func:`~cc_torchrl.trainers.build_policy`).
        loc: the normalization's location, or ``None`` for a run without normalization.
        scale: its scale.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> inner = TensorDictModule(lambda obs: obs[..., :1], ["observation"], ["action"])
        >>> policy = DeterministicPolicy(inner, loc=torch.ones(3), scale=2 * torch.ones(3))
        >>> policy(TensorDict({"observation": torch.tensor([[3.0, 0.0, 0.0]])}, [1]))["action"]
        tensor([[1.]])
    """

    def __init__(self, policy, loc: torch.Tensor | None = None,
                 scale: torch.Tensor | None = None, *, observation_key="observation", action_key="action") -> None:
        super().__init__()
        self.policy = policy
        self.observation_key, self.action_key = observation_key, action_key
        self.in_keys, self.out_keys = [observation_key], [action_key]
        self.normalizes = loc is not None
        if self.normalizes:
            self.register_buffer("loc", torch.as_tensor(loc, dtype=torch.float32).clone())
            self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).clone())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the deterministic action for ``tensordict``'s observation."""
        obs = tensordict.get(self.observation_key)
        if self.normalizes:
            obs = (obs - self.loc) / self.scale
        inner = TensorDict({self.observation_key: obs}, batch_size=tensordict.batch_size, device=tensordict.device)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            inner = self.policy(inner)
        tensordict.set(self.action_key, inner.get(self.action_key))
        return tensordict


class PolicyProgram(torch.nn.Module):
    """``observation [B, obs_dim] -> action [B, act_dim]``: a :class:`DeterministicPolicy` without
    tensordicts at its edges, the module :meth:`Agent.export` hands to ``torch.export``."""

    def __init__(self, policy: DeterministicPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """The actions ``[B, act_dim]`` for the observations ``[B, obs_dim]``."""
        # a leading batch dimension of one: the batch size is then compared with no constant while the
        # program is traced (SD3's critics compare batch shapes), so that the program takes any batch
        td = TensorDict({self.policy.observation_key: observation.unsqueeze(0)},
                        batch_size=(1, *observation.shape[:-1]))
        return self.policy(td).get(self.policy.action_key).squeeze(0)


# -- the agent -------------------------------------------------------------------------------------


class Agent:
    """A trained policy and the run it came from (:func:`load_agent` builds it).

    Attributes:
        policy: the deterministic acting policy, a TensorDict module reading ``observation`` (the task's
            own: it normalizes as trained) and writing ``action``; usable in a TorchRL rollout of
            :meth:`make_env`'s environment.
        config: the run's resolved config (read-only).
        frames: the frames the checkpoint had trained on.
        checkpoint: the checkpoint folder it was loaded from.
        run_dir: the run directory.
        eval_return: the mean evaluation return recorded with the best checkpoint (``None`` for others).
        observation_dim: the size of an observation.
        action_dim: the size of an action.
        device: where the policy runs.
    """

    def __init__(self, policy: DeterministicPolicy, config: DictConfig, *, frames: int, checkpoint: Path,
                 run_dir: Path, observation_dim: int, action_dim: int, device: torch.device,
                 eval_return: float | None = None) -> None:
        self.policy, self.config, self.frames = policy, config, frames
        self.checkpoint, self.run_dir, self.eval_return = checkpoint, run_dir, eval_return
        self.observation_dim, self.action_dim, self.device = observation_dim, action_dim, device

    def __repr__(self) -> str:
        cfg = self.config
        return f"Agent({cfg.loss.name} on {cfg.env.name}, {self.frames} frames, checkpoint={str(self.checkpoint)!r})"

    @property
    def max_episode_steps(self) -> int:
        """The episode length the run evaluated with (``env.max_episode_steps``, else the task's own limit)."""
        from cc_torchrl.envs import env_spec

        return int(self.config.env.max_episode_steps or env_spec(self.config.env.name).max_episode_steps or 1000)

    def make_env(self, **overrides):
        """The run's environment (:func:`~cc_torchrl.envs.make_env` with the run's config), without the
        observation normalization, which the policy does itself.

        Keyword Args:
            overrides: any of ``seed`` (default: the run's evaluation seed, ``seed + 10000``), ``device``,
                ``max_episode_steps``, ``reward_scale``, ``num_envs``, ``vectorization``,
                ``render_mode`` (``"rgb_array"`` for videos), ``track_episode_starts``.
        """
        from cc_torchrl.envs import make_env

        unknown = sorted(set(overrides) - set(ENV_OVERRIDES))
        if unknown:
            raise TypeError(f"make_env() got {unknown}; expected keyword arguments among {list(ENV_OVERRIDES)} (the "
                            "policy normalizes observations itself).")
        cfg = self.config.env
        kwargs = dict(seed=int(self.config.seed) + 10_000, reward_scale=cfg.reward_scale,
                      max_episode_steps=cfg.max_episode_steps, track_episode_starts=False)
        kwargs.update(overrides)
        return make_env(cfg.name, **kwargs)

    @torch.no_grad()
    def act(self, observation):
        """The deterministic action for ``observation`` (``[obs_dim]`` or a batch ``[..., obs_dim]``).

        A NumPy array (or a list) in, a NumPy array out; a tensor in, a tensor out (on the input's device).

        Raises:
            AgentError: an observation whose last dimension is not ``observation_dim``.
        """
        as_numpy = not isinstance(observation, torch.Tensor)
        obs = torch.as_tensor(np.asarray(observation) if as_numpy else observation)
        if obs.dim() == 0 or obs.shape[-1] != self.observation_dim:
            raise AgentError(f"observation of shape {tuple(obs.shape)} is not supported; expected [..., "
                             f"{self.observation_dim}] ({self.config.env.name}'s observations).")
        source = obs.device
        td = TensorDict({"observation": obs.to(self.device, torch.float32)}, batch_size=obs.shape[:-1])
        action = self.policy(td).get("action")
        return action.cpu().numpy() if as_numpy else action.to(source)

    def program(self):
        """The policy as a ``torch.export`` program (an ``ExportedProgram``): ``observation [B, obs_dim]``
        (float32) in, ``action [B, act_dim]`` out, for any ``B >= 1``; the normalization is part of it."""
        module = PolicyProgram(self.policy).eval()
        example = torch.zeros(3, self.observation_dim, device=self.device)
        with torch.no_grad():
            module(example)  # the engine's caches (SD3's actors' bounds) hold real tensors before tracing
        batch = torch.export.Dim("batch", min=1)
        return torch.export.export(module, (example,), dynamic_shapes=({0: batch},))

    def export(self, path: str | Path) -> Path:
        """Write the policy to ``path``: a ``torch.export`` program (:meth:`program`, saved with
        ``torch.export.save``; load it with ``torch.export.load(path).module()``), or an ONNX model where
        ``path`` ends in ``.onnx`` (the ``onnx`` package needed). Written to a temporary file renamed into
        place: a failed export leaves nothing.

        Raises:
            AgentError: ``.onnx`` without the ``onnx`` package.
            OSError: ``path`` cannot be written.
        """
        path = Path(path)
        onnx = path.suffix == ".onnx"
        if onnx:
            import importlib.util

            missing = [p for p in ("onnx", "onnxscript") if importlib.util.find_spec(p) is None]
            if missing:
                raise AgentError(f"export path {str(path)!r} asks for ONNX, which needs {' and '.join(missing)}; "
                                 "expected them installed (pip install 'cc_torchrl[onnx]') or a .pt2 path.")
        tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
        try:
            if onnx:
                example = torch.zeros(3, self.observation_dim, device=self.device)
                batch = torch.export.Dim("batch", min=1)
                # the exporter logs each torchvision operator it skips when torchvision is missing
                quiet, level = logging.getLogger("torch.onnx"), logging.getLogger("torch.onnx").level
                quiet.setLevel(logging.ERROR)
                try:
                    program = torch.onnx.export(PolicyProgram(self.policy).eval(), (example,), dynamo=True,
                                                input_names=["observation"], output_names=["action"], verbose=False,
                                                dynamic_shapes=({0: batch},))
                finally:
                    quiet.setLevel(level)
                program.save(str(tmp))
            else:
                torch.export.save(self.program(), tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path


def load_agent(run_dir: str | Path, checkpoint: str | Path = "last", *, device: str | torch.device = "cpu") -> Agent:
    """The agent a ``cc-train`` run trained: its deterministic policy, its environment, its config.

    Args:
        run_dir: the run directory (``hydra.run.dir``: ``outputs/<date>/<time>``).
        checkpoint: ``"last"`` (the newest intact checkpoint), ``"best"`` (the best evaluation's) or a
            checkpoint folder.
        device: where the policy runs.

    Raises:
        AgentError: see :func:`~cc_torchrl.agent.resolve_checkpoint`; or a checkpoint that does not load (its
            state is not plain tensors and values, or does not fit the networks its config builds).
    """
    from cc_torchrl.algorithms import spec_named
    from cc_torchrl.envs import make_env, observation_dim
    from cc_torchrl.trainers.builders import build_loss, build_policy

    run_dir = Path(run_dir)
    path = resolve_checkpoint(run_dir, checkpoint)
    try:
        state = read_state(path, map_location="cpu")
    except CheckpointDamaged as err:
        raise AgentError(f"checkpoint={str(checkpoint)!r} ({path}) cannot be read: {err}; expected a checkpoint "
                         "cc-train wrote.") from None
    saved = state.get("config") if isinstance(state, dict) else None
    if not saved or "loss" not in state:
        raise AgentError(f"checkpoint={str(checkpoint)!r} ({path}) holds no config or networks; expected a checkpoint "
                         "cc-train wrote.")
    cfg = OmegaConf.create(saved)
    OmegaConf.set_readonly(cfg, True)
    env = make_env(cfg.env.name, seed=int(cfg.seed), track_episode_starts=False)
    device = torch.device(device)
    try:
        loss = build_loss(cfg.loss, cfg.network, env, env_name=cfg.env.name)
        loss.load_state_dict(state["loss"])
        policy = build_policy(loss.to(device), cfg.loss, env, algorithm=spec_named(cfg.loss.name))
    except (RuntimeError, KeyError, TypeError, ValueError) as err:
        raise AgentError(f"checkpoint={str(checkpoint)!r} ({path}) does not fit the networks its config builds "
                         f"({type(err).__name__}: {one_line(err)[:200]}); expected a checkpoint cc-train "
                         "wrote.") from None
    obs_dim, act_dim = observation_dim(env), int(env.action_spec.shape[-1])
    env.close()
    stats = state.get("observation_stats")
    loc, scale = stats if stats is not None else (None, None)
    deterministic = DeterministicPolicy(policy, loc, scale).to(device).eval()
    eval_return = read_manifest(path).get("eval_return")
    return Agent(deterministic, cfg, frames=int(state["frames"]), checkpoint=path, run_dir=run_dir,
                 observation_dim=obs_dim, action_dim=act_dim, device=device, eval_return=eval_return)
