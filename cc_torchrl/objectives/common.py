"""The actor-critic base every cc_torchrl loss stands on.

:class:`ActorCriticLoss` holds the plumbing the four losses share -- functional parameters
and their target copies, the vectorized critic ensemble, the Bellman target, the critic loss
with its priority write and importance weights, the diagnostics -- so that each loss file is
left with its own formula and nothing else.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor
from torchrl.data.tensor_specs import Bounded, Composite, TensorSpec
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator, distance_loss
from torchrl.objectives.value import TD0Estimator

from cc_torchrl.objectives import functional as F
from cc_torchrl.objectives.engine import CriticEnsemble, DeterministicActor

__all__ = ["ActorCriticLoss", "LOSS_FUNCTIONS", "REDUCTIONS"]

#: Critic distances a loss accepts as ``loss_function``.
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
#: Reductions a loss accepts as ``reduction`` (``None`` means ``"mean"``, as in TorchRL).
REDUCTIONS = ("mean", "sum", "none")


def cache_entry(loss: LossModule, name: str, build, keep=None):
    """``build()``, kept under ``name`` in ``loss``'s TorchRL cache until TorchRL erases it.

    The store is the one TorchRL's ``_cache_values`` keeps views in (the loss's ``_cache``),
    so the only thing that drops an entry is TorchRL's ``LossModule._erase_cache``: on
    ``.to()``, ``.double()`` and the like (TorchRL's ``_apply``), and, for the cc_torchrl
    losses, on ``load_state_dict``, ``set_keys`` and ``set_vmap_randomness``. Unlike
    ``_cache_values``, a kept entry is also read under ``torch.compile`` (the traced code finds
    the objects built eagerly); a missing one is built there without being kept. ``keep``
    (``value -> bool``) may refuse to keep a value (a lazy module's parameters, not yet
    initialized).
    """
    cache = loss.__dict__.get("_cache")  # read as TorchRL's _cache_values reads it
    if cache is not None:
        value = cache.get(name)
        if value is not None:
            return value
    value = build()
    if not torch.compiler.is_compiling() and (keep is None or keep(value)):
        if cache is None:
            loss._cache = cache = {}
        cache[name] = value
    return value


def _initialized(params) -> bool:
    """Whether a parameter collection has no lazy entries left to initialize (TorchRL fills them on access)."""
    return not getattr(params, "uninitialized_keys", None)


def check_choice(name: str, value, choices: Sequence) -> None:
    """Raise a ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not supported; expected one of {list(choices)}.")


def check_positive_int(name: str, value) -> None:
    """Raise unless ``value`` is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r} is not supported; expected an integer >= 1.")


def _out_of_range(tensor: Tensor, positive: bool | None) -> bool:
    """Whether an entry is not finite, or (``positive``) ``<= 0``, or (``positive=False``) ``< 0``."""
    bad = ~tensor.isfinite()
    if positive is not None:
        bad |= (tensor <= 0) if positive else (tensor < 0)
    return bool(bad.any())


def check_non_negative(name: str, value) -> None:
    """Raise unless every entry of ``value`` is a finite number >= 0."""
    if _out_of_range(torch.as_tensor(value, dtype=torch.float64), positive=False):
        raise ValueError(f"{name}={value!r} is not supported; expected a finite value >= 0.")


def as_float_tensor(name: str, value, owner: str, like: Tensor | None = None) -> Tensor:
    """``value`` as a floating-point tensor, detached and copied (on ``like``'s device and dtype where given).

    A value that is neither a number nor a tensor (nor a list of numbers) raises a
    ``ValueError`` naming ``owner``, ``name`` and the value.
    """
    try:
        if like is not None:
            tensor = torch.as_tensor(value, dtype=like.dtype, device=like.device)
        else:
            tensor = torch.as_tensor(value)
            if not tensor.dtype.is_floating_point:
                tensor = tensor.to(torch.get_default_dtype())
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{owner}: {name}={value!r} is not supported; "
                         f"expected a number or a tensor ({err}).") from None
    return tensor.detach().clone()


def checked_bounds(low, high, owner: str) -> tuple[Tensor, Tensor]:
    """Checked ``(low, high)`` of an acting module: tensors of one shape, ``low < high`` in every dimension, no NaN.

    ``high`` takes ``low``'s dtype and device; either bound may be infinite. Each violation
    raises a ``ValueError`` naming ``owner``, the bound and its value.
    """
    low = as_float_tensor("low", low, owner)
    high = as_float_tensor("high", high, owner, like=low)
    if low.dim() == 0:
        raise ValueError(f"{owner}: low={low.tolist()!r} is not supported; expected one bound per action "
                         "dimension (a tensor with at least one dimension).")
    if low.shape != high.shape:
        raise ValueError(f"{owner}: high has shape {tuple(high.shape)} and low {tuple(low.shape)}; "
                         "expected one shape (one bound per action dimension).")
    if bool(low.isnan().any()) or bool(high.isnan().any()):
        raise ValueError(f"{owner}: low={low.tolist()!r}, high={high.tolist()!r} hold NaN; expected numbers.")
    if not bool((low < high).all()):
        raise ValueError(f"{owner}: low={low.tolist()!r} is not below high={high.tolist()!r} in every "
                         "dimension; expected low < high.")
    return low, high


def check_per_dimension(name: str, value, low: Tensor, owner: str, *, positive: bool | None) -> Tensor:
    """``value`` (a number or a tensor broadcastable to ``low``) as a tensor like ``low``, checked.

    Finite and ``>= 0`` (``positive=False``), ``> 0`` (``True``) or of either sign (``None``);
    a violation raises a ``ValueError`` naming ``owner``, ``name`` and the value.
    """
    tensor = as_float_tensor(name, value, owner, like=low)
    try:
        fits = torch.broadcast_shapes(tensor.shape, low.shape) == low.shape
    except RuntimeError:
        fits = False
    if not fits:
        raise ValueError(f"{owner}: {name} has shape {tuple(tensor.shape)}; expected a number or a shape that "
                         f"broadcasts to the bounds' {tuple(low.shape)}.")
    if _out_of_range(tensor, positive):
        expected = "finite" if positive is None else "finite and > 0" if positive else "finite and >= 0"
        raise ValueError(f"{owner}: {name}={tensor.tolist()!r} is not supported; expected values {expected}.")
    return tensor


def action_bounds(action_spec: TensorSpec | None, action_key: NestedKey, owner: str) -> tuple[Tensor, Tensor]:
    """The per-dimension ``(low, high)`` bounds of a bounded action spec.

    A :class:`~torchrl.data.Composite` spec is indexed with ``action_key`` first.
    """
    if isinstance(action_spec, Composite):
        container = action_spec[action_key[:-1]] if isinstance(action_key, tuple) and len(action_key) > 1 else action_spec
        action_spec = action_spec[action_key]
        if action_spec is not None and len(container.shape):
            action_spec = action_spec[(0,) * len(container.shape)]
    if not isinstance(action_spec, Bounded):
        raise ValueError(
            f"{owner}: action_spec={action_spec!r} is not supported; expected a "
            "torchrl.data.Bounded spec (or a Composite holding one under the action key)."
        )
    low, high = action_spec.space.low, action_spec.space.high
    if bool((low > high).any()):
        raise ValueError(f"{owner}: action_spec has a low bound above its high bound ({low} > {high}).")
    return low.clone(), high.clone()


def resolve_bounds(
    action_spec: TensorSpec | None, bounds, action_key: NestedKey, owner: str
) -> tuple[Tensor, Tensor]:
    """The action bounds from exactly one of ``action_spec`` and ``bounds``, as TorchRL's TD3 takes them.

    ``bounds`` is ``(low, high)``: numbers or tensors (one value per action dimension), made
    floating-point tensors by ``as_float_tensor`` (``high`` in ``low``'s dtype and device).

    Examples:
        >>> resolve_bounds(None, (-2.0, 2.0), "action", "TD3Loss")
        (tensor(-2.), tensor(2.))
    """
    if (action_spec is None) == (bounds is None):
        raise ValueError(
            f"{owner}: got action_spec={action_spec!r} and bounds={bounds!r}; expected one of "
            "action_spec and bounds, but not both."
        )
    if action_spec is not None:
        return action_bounds(action_spec, action_key, owner)
    try:
        low, high = bounds
    except (TypeError, ValueError):
        raise ValueError(f"{owner}: bounds={bounds!r} is not supported; expected a pair (low, high).") from None
    low = as_float_tensor("bounds' low", low, owner)
    high = as_float_tensor("bounds' high", high, owner, like=low)
    if bool((low > high).any()):
        raise ValueError(f"{owner}: bounds={bounds!r} has a low bound above its high bound.")
    return low, high


def reject_deprecated(owner: str, *, gamma=None, priority_key=None) -> None:
    """Refuse the constructor arguments TorchRL's losses accept only to point to their replacement.

    TorchRL raises on both as well: the discount belongs to the value estimator and the
    priority key to ``set_keys``.
    """
    if gamma is not None:
        raise TypeError(
            f"{owner}: gamma={gamma!r} in the constructor is not supported (TorchRL deprecated it too); "
            "expected loss.make_value_estimator(gamma=...)."
        )
    if priority_key is not None:
        raise RuntimeError(
            f"{owner}: priority_key={priority_key!r} in the constructor is not supported (TorchRL deprecated "
            "it too); expected loss.set_keys(priority=...)."
        )


class ActorCriticLoss(LossModule):
    """Shared base of :class:`DDPGLoss`, :class:`TD3Loss`, :class:`SACLoss` and :class:`SD3Loss`.

    It converts the actor and critic modules into functional parameters (with target copies
    that TorchRL's :class:`~torchrl.objectives.SoftUpdate` and
    :class:`~torchrl.objectives.HardUpdate` find), stacks the critic ensemble so that all its
    members run in one vectorized call, and provides the pieces every loss needs. Subclasses
    write only their formula, in ``actor_loss``, ``value_loss`` and ``forward``.

    Args:
        actor_network: the actor, or a list of actors (one per ensemble member).
        critic_network: the critic, or a list of critics (one per ensemble member). A single
            module is expanded to the ensemble size, every member's parameters resampled
            independently within the range of the module's own values, as TorchRL does.

    Keyword Args:
        num_actor_nets: ``None`` for a single actor, or the number of stacked actors.
        num_qvalue_nets: the number of critics in the ensemble.
        bounds: the per-dimension ``(low, high)`` action bounds where the loss needs them
            (from ``resolve_bounds``), else ``None``.
        action_spec: the action spec as given, kept for the losses that read it later.
        loss_function: the critic's distance, one of ``"l2"``, ``"l1"``, ``"smooth_l1"``.
        delay_actor: whether to keep a target copy of the actor.
        delay_qvalue: whether to keep a target copy of the critics.
        separate_losses: if ``True``, parameters the critic shares with the actor are trained by
            the actor loss only.
        reduction: ``"mean"``, ``"sum"``, ``"none"``, or ``None`` for ``"mean"``.
        use_prioritized_weights: ``True``/``"auto"`` to weight the losses by the
            ``priority_weight`` entry when it is present, ``False`` to ignore it.
        deactivate_vmap: run the generic (module) path's ensemble calls as a loop over the
            members instead of ``torch.vmap``, as TorchRL's argument of that name does.
    """

    @dataclass
    class _AcceptedKeys:
        """The tensordict keys a loss reads or writes; rename any with ``set_keys``.

        Attributes:
            action: the action taken, read from the batch; also the actor's output key.
            state_action_value: the critic's output key.
            priority: where the per-sample TD error is written (the prioritized sampler's
                priority key).
            reward: the reward, read under ``"next"``.
            done: the done flag, under ``"next"``; read by the multi-step estimators (TD(1),
                TD(lambda)) to cut trajectories, never to stop bootstrapping.
            terminated: the termination flag, under ``"next"``; the only flag that stops
                bootstrapping.
            priority_weight: the importance weight written by a prioritized sampler.
        """

        action: NestedKey = "action"
        state_action_value: NestedKey = "state_action_value"
        priority: NestedKey = "td_error"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        priority_weight: NestedKey = "priority_weight"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda)
    #: Attribute name of the critic; TorchRL's DDPG calls its critic ``value_network``.
    critic_name: str = "qvalue_network"
    #: Whether the critics are one stacked ensemble (TorchRL's TD3 and SAC; even of one
    #: member) or a single unstacked critic (TorchRL's DDPG).
    stacked_critic: bool = True
    #: The ``tensor_keys`` entry the value estimator reads the next-state value from.
    value_estimator_key: str = "state_action_value"

    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    qvalue_network: TensorDictModule
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams
    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: TensorDictModule | Sequence[TensorDictModule],
        critic_network: TensorDictModule | Sequence[TensorDictModule],
        *,
        num_actor_nets: int | None,
        num_qvalue_nets: int,
        bounds: tuple[Tensor, Tensor] | None,
        action_spec: TensorSpec | None,
        loss_function: str,
        delay_actor: bool,
        delay_qvalue: bool,
        separate_losses: bool,
        reduction: str | None,
        use_prioritized_weights: str | bool,
        deactivate_vmap: bool = False,
    ) -> None:
        owner = type(self).__name__
        if reduction is None:
            reduction = "mean"
        check_choice(f"{owner}: loss_function", loss_function, LOSS_FUNCTIONS)
        check_choice(f"{owner}: reduction", reduction, REDUCTIONS)
        check_choice(f"{owner}: use_prioritized_weights", use_prioritized_weights, (True, False, "auto"))
        check_positive_int(f"{owner}: num_qvalue_nets", num_qvalue_nets)
        super().__init__()
        self.loss_function = loss_function
        self.reduction = reduction
        self.use_prioritized_weights = use_prioritized_weights
        self.delay_actor = delay_actor
        self.delay_qvalue = delay_qvalue
        self.num_actor_nets = num_actor_nets
        self.num_qvalue_nets = num_qvalue_nets
        self.deactivate_vmap = bool(deactivate_vmap)
        self._in_keys = None

        actor_network = self._as_members(actor_network, num_actor_nets, "actor_network")
        critic_network = self._as_members(
            critic_network, num_qvalue_nets if self.stacked_critic else None, self.critic_name
        )
        self.convert_to_functional(
            actor_network, "actor_network", num_actor_nets, create_target_params=delay_actor
        )
        policy_params = None
        if separate_losses:
            actors = actor_network if isinstance(actor_network, list) else [actor_network]
            policy_params = [p for actor in actors for p in actor.parameters()]
        self.convert_to_functional(
            critic_network,
            self.critic_name,
            num_qvalue_nets if self.stacked_critic else None,
            create_target_params=delay_qvalue,
            compare_against=policy_params,
        )

        low, high = bounds if bounds is not None else (torch.zeros(0), torch.zeros(0))
        device = next(iter(self.actor_network_params.values(True, True))).device
        self.register_buffer("action_low", low.to(device))
        self.register_buffer("action_high", high.to(device))
        self._action_spec = action_spec
        self._build_engine()

    def _register_action_buffer(self, name: str, value: float | Tensor) -> None:
        """Register ``value`` (a scalar or one value per action dimension) as a buffer beside the bounds."""
        low = self.action_low
        self.register_buffer(name, torch.as_tensor(value, dtype=low.dtype, device=low.device).clone())

    @staticmethod
    def _as_members(network, count: int | None, name: str):
        """Return the form ``convert_to_functional`` takes for an ensemble of ``count``."""
        if isinstance(network, (list, tuple)):
            if count is None or len(network) != count:
                expected = "a single module" if count is None else f"{count} modules"
                raise ValueError(f"{name}: got a list of {len(network)} modules, expected {expected}.")
            return list(network)
        return network

    # -- the evaluation engine (cc_torchrl.objectives.engine), kept as TorchRL cache entries ----

    #: ``role -> (engine, parameter collection)`` of :meth:`_prepared`.
    _ROLES = {
        "actor": ("actor_engine", "actor_network_params"),
        "target_actor": ("actor_engine", "target_actor_params"),
        "critic": ("critic_engine", "critic_params"),
        "frozen_critic": ("critic_engine", "frozen_critic_params"),
        "target_critic": ("critic_engine", "target_critic_params"),
    }

    def _prepared(self, role: str):
        """What the engine of ``role`` (a key of ``_ROLES``) runs on, as a cache entry.

        The raw tensors of the collection on the fast path (read once; optimizers and target
        updaters move them in place), the collection itself on the module path.
        """
        engine, params = self._ROLES[role]
        return cache_entry(
            self, f"prepared_{role}", lambda: getattr(self, engine).prepare(getattr(self, params)), _initialized
        )

    @property
    def network_paths(self) -> dict[str, str]:
        """Which path each network runs on: ``"raw tensors"``, or ``"TensorDict modules: <reason>"``.

        Keyed ``"actor"`` and the critic's name without ``_network`` (``"qvalue"``; DDPG's
        ``"value"``). The raw-tensor path takes the shapes of :mod:`cc_torchrl.modules`' builders
        and of TorchRL's examples (see :mod:`cc_torchrl.objectives.engine`); the reason names
        what else a module holds. Also shown in ``repr(loss)``.

        Examples:
            >>> import torch
            >>> from torchrl.data import Bounded
            >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
            >>> from cc_torchrl.objectives import TD3Loss
            >>> spec = Bounded(-torch.ones(1), torch.ones(1), (1,))
            >>> critic = make_qvalue(2, 1, hidden_sizes=(4,))
            >>> _ = critic.module.insert(1, torch.nn.LayerNorm(4))  # a LayerNorm after the first layer
            >>> TD3Loss(make_deterministic_actor(2, spec, hidden_sizes=(4,)), critic, action_spec=spec).network_paths
            {'actor': 'raw tensors', 'qvalue': "TensorDict modules: its MLP's layer 1 is a LayerNorm (...)"}
        """
        return {"actor": self.actor_engine.path, self.critic_name.removesuffix("_network"): self.critic_engine.path}

    def __repr__(self) -> str:
        # tensordict's repr (the children, in_keys, out_keys), then the paths on a last line
        return f"{super().__repr__()[:-1]},\n    network_paths={self.network_paths})"

    @property
    def critic_engine(self) -> CriticEnsemble:
        """The critics, as :class:`~cc_torchrl.objectives.engine.CriticEnsemble` runs them."""
        return cache_entry(
            self,
            "critic_engine",
            lambda: CriticEnsemble(
                self.critic,
                action_key=self.tensor_keys.action,
                value_key=self.tensor_keys.state_action_value,
                stacked=self.stacked_critic,
                randomness=self.vmap_randomness,
                pseudo_vmap=self.deactivate_vmap,
            ),
        )

    @property
    def actor_engine(self) -> DeterministicActor:
        """The actor, as :class:`~cc_torchrl.objectives.engine.DeterministicActor` runs it."""
        return cache_entry(
            self,
            "actor_engine",
            lambda: DeterministicActor(
                self.actor_network,
                action_key=self.tensor_keys.action,
                stacked=self.num_actor_nets is not None,
                randomness=self.vmap_randomness,
                pseudo_vmap=self.deactivate_vmap,
            ),
        )

    def _build_engine(self) -> None:
        """Drop the engine (and every other cache entry: TorchRL's ``_erase_cache``) and build it anew."""
        self._erase_cache()
        self.critic_engine  # noqa: B018 (built now, so that compiled code finds it)
        self.actor_engine  # noqa: B018

    def load_state_dict(self, state_dict, *args, **kwargs):  # noqa: D102 (nn.Module's)
        out = super().load_state_dict(state_dict, *args, **kwargs)
        self._build_engine()  # ``assign=True`` replaces the tensors the fast paths hold
        return out

    def set_vmap_randomness(self, value) -> None:  # noqa: D102 (documented in TorchRL)
        super().set_vmap_randomness(value)
        self._build_engine()

    # -- access to the critic under its TorchRL name ---------------------------------------

    @property
    def critic(self) -> TensorDictModule:
        """The (parameter-free) critic module."""
        return getattr(self, self.critic_name)

    @property
    def critic_params(self) -> TensorDictParams:
        """The trainable critic parameters, stacked over the ensemble."""
        return getattr(self, f"{self.critic_name}_params")

    @property
    def frozen_critic_params(self) -> TensorDictBase:
        """The critic parameters detached from autograd, for the actor's pass.

        They share storage with :attr:`critic_params`, so optimizer steps show through; the
        view is made once, as a cache entry.
        """
        # ``.data``, not ``.detach()``: a locked tensordict keeps its ``detach()`` result, which
        # would outlive a ``.double()`` or ``.to(device)`` of the loss
        return cache_entry(self, "frozen_critic_params", lambda: self.critic_params.data)

    @property
    def target_critic_params(self) -> TensorDictBase:
        """The target critic parameters, stacked over the ensemble."""
        return self._target_params(self.critic_name)

    @property
    def target_actor_params(self) -> TensorDictBase:
        """The target actor parameters (the actor's own, detached, without ``delay_actor``)."""
        return self._target_params("actor_network")

    def _target_params(self, name: str) -> TensorDictBase:
        # TorchRL's ``target_<name>_params`` builds a fresh detached view on every access where
        # the loss keeps no target copy; the view is kept, as a cache entry (a lazy module's once
        # TorchRL has initialized it)
        key = f"target_{name}_params"
        return cache_entry(self, key, lambda: getattr(self, key), _initialized)

    # -- keys --------------------------------------------------------------------------------

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._value_estimator_keys())
        self._in_keys = None
        if "_action_spec" in self.__dict__:  # constructed: the engine reads the keys
            self._build_engine()

    def _value_estimator_keys(self) -> dict[str, NestedKey]:
        keys = self.tensor_keys
        return {
            "value": getattr(keys, self.value_estimator_key),
            "reward": keys.reward,
            "done": keys.done,
            "terminated": keys.terminated,
        }

    @property
    def in_keys(self) -> list[NestedKey]:
        """Every input entry the loss reads (the keyword names of the tensordict-free call)."""
        if self._in_keys is None:
            action = self.tensor_keys.action
            critic_state = [key for key in self.critic.in_keys if key != action]
            keys = {
                unravel_key(key)
                for key in (
                    action,
                    ("next", self.tensor_keys.reward),
                    ("next", self.tensor_keys.done),
                    ("next", self.tensor_keys.terminated),
                    *self.actor_network.in_keys,
                    *(("next", key) for key in self.actor_network.in_keys),
                    *self.critic.in_keys,
                    *(("next", key) for key in critic_state),
                )
            }
            self._in_keys = sorted(keys, key=str)
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values) -> None:
        self._in_keys = values

    # -- value estimator ---------------------------------------------------------------------

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Choose the return estimator of the critic target: TD(0) (default), TD(1) or TD(lambda).

        TorchRL's own estimator classes compute the target from the loss's next-state value
        (``value_network=None``), as TorchRL's TD3 and SAC do; ``gamma``, ``lmbda`` and the
        other hyperparameters are theirs. TD(1) and TD(lambda) read a batch laid out as
        trajectories (time the last batch dimension) and cut them at ``("next", "done")``.
        The default TD(0) estimator is computed in one fused expression that equals
        TorchRL's ``TD0Estimator``'s.

        Examples:
            >>> import torch
            >>> from cc_torchrl.modules import make_deterministic_actor, make_qvalue
            >>> from cc_torchrl.objectives import DDPGLoss
            >>> from torchrl.data import Bounded
            >>> from torchrl.objectives import ValueEstimators
            >>> spec = Bounded(-torch.ones(1), torch.ones(1), (1,))
            >>> loss = DDPGLoss(make_deterministic_actor(2, spec, hidden_sizes=(4,)),
            ...                 make_qvalue(2, 1, hidden_sizes=(4,)))
            >>> float(loss.make_value_estimator(gamma=0.98).value_estimator.gamma)
            0.98...
            >>> type(loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.99, lmbda=0.9).value_estimator).__name__
            'TDLambdaEstimator'
        """
        gamma = hyperparams.get("gamma")
        if gamma is not None and not (0.0 <= float(gamma) <= 1.0):
            raise ValueError(f"{type(self).__name__}: gamma={gamma!r} is not supported; expected 0 <= gamma <= 1.")
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys=self._value_estimator_keys(),
            value_network=None,
            **hp,
        )
        return self

    # -- shared computations -----------------------------------------------------------------

    def _bellman_target(self, tensordict: TensorDictBase, next_value: Tensor) -> Tensor:
        """The critic target from ``V(s')`` by the loss's value estimator; ``next_value`` may carry leading dims.

        The default :class:`~torchrl.objectives.value.TD0Estimator` is the fused
        ``r + gamma^n (1 - terminated) V(s')``, with ``n`` the batch's ``steps_to_next_obs``
        where TorchRL's ``MultiStep`` wrote one (else 1), as TorchRL's estimator reads it;
        any other estimator (TD(1), TD(lambda), a TD(0) with options) gets the next-state
        value under its value key and computes the target itself, with the leading
        dimensions in front of the batch.
        """
        estimator = self.value_estimator
        batch = tensordict.batch_size
        keys = self.tensor_keys
        steps_key = estimator.tensor_keys.steps_to_next_obs
        steps = tensordict.get(steps_key, None)
        if type(estimator) is TD0Estimator and not estimator.average_rewards:
            reward = tensordict.get(("next", keys.reward)).reshape(batch)
            terminated = tensordict.get(("next", keys.terminated)).reshape(batch)
            gamma = estimator.gamma if steps is None else estimator.gamma ** steps.reshape(batch)
            return F.td0_target(reward, terminated, next_value, gamma)
        lead = next_value.shape[: next_value.dim() - len(batch)]
        entries = {}
        for key in (keys.reward, keys.done, keys.terminated):
            value = tensordict.get(("next", key), None)
            if value is None and key == keys.done:  # a batch without done flags: only terminations cut
                value = tensordict.get(("next", keys.terminated))
            entries[unravel_key(("next", key))] = value.expand(*lead, *value.shape)
        reward = entries[unravel_key(("next", keys.reward))]
        entries[unravel_key(("next", estimator.tensor_keys.value))] = next_value.reshape(reward.shape)
        if steps is not None:
            entries[unravel_key(steps_key)] = steps.expand(*lead, *steps.shape)
        inputs = TensorDict(entries, batch_size=[*lead, *batch], device=next_value.device)
        return estimator.value_estimate(inputs).reshape(next_value.shape)

    def _next_inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The next-state entries the actor and critics read.

        The batch's own ``"next"`` entry: the fast paths only read from it, and the module
        paths select their inputs into a new tensordict before they write.
        """
        return tensordict.get("next")

    def _critic_loss(
        self, tensordict: TensorDictBase, pred: Tensor, target: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Distance between each critic and its target, summed over the ensemble.

        Writes ``|Q - y|`` (the largest over the ensemble) into ``tensordict`` under the
        priority key, and weights the reduction by the importance weights when present.

        Returns:
            ``(loss, td_error, squared)``: ``td_error`` is ``max_i |Q_i - y|`` per sample (the
            priority written), ``squared`` is ``(Q_i - y)^2`` per critic and sample, detached
            (the ``td_error`` of TorchRL's DDPG and TD3 metadata; with ``"l2"`` the loss's own
            squares).
        """
        target = target.expand_as(pred)
        delta = pred - target
        if self.loss_function == "l2":
            squares = delta.square()  # what mse_loss computes, with delta reused
            per_sample = squares.sum(0)
            squared = squares.detach()
        else:
            per_sample = distance_loss(pred, target, loss_function=self.loss_function).sum(0)
            squared = delta.detach().square()
        td_error = delta.detach().abs().amax(0)
        tensordict.set(self.tensor_keys.priority, td_error)
        return self._reduce(per_sample, tensordict), td_error, squared

    def _reduce(self, loss: Tensor, tensordict: TensorDictBase) -> Tensor:
        weights = self._maybe_get_priority_weight(tensordict)
        return self._reduce_loss(loss, tensordict=tensordict, weights=weights)

    @staticmethod
    @torch.no_grad()
    def _critic_diagnostics(pred: Tensor, target: Tensor, td_error: Tensor) -> dict[str, Tensor]:
        """Detached summaries of the critic ensemble (the docs' "Diagnostics" of each algorithm)."""
        pred = pred.detach()
        q_min, q_max = torch.aminmax(pred)
        out = {
            "q_mean": pred.mean(),
            "q_max": q_max,
            "q_min": q_min,
            "target_mean": target.detach().mean(),
            "td_error_mean": td_error.mean(),
        }
        if pred.shape[0] > 1:
            low, high = torch.aminmax(pred, dim=0)
            out["q_gap"] = (high - low).mean()
        return out
