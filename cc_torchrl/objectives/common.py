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
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict import TensorDict
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn
from torchrl.data.tensor_specs import Bounded, Composite, TensorSpec
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, _vmap_func, dispatch_value_estimator, distance_loss
from torchrl.objectives.value import TD0Estimator

from cc_torchrl.objectives import functional as F

__all__ = ["ActorCriticLoss", "LOSS_FUNCTIONS", "REDUCTIONS"]

#: Critic distances a loss accepts as ``loss_function``.
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
#: Reductions a loss accepts as ``reduction`` (``None`` means ``"mean"``, as in TorchRL).
REDUCTIONS = ("mean", "sum", "none")


def check_choice(name: str, value, choices: Sequence) -> None:
    """Raise a ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not supported; expected one of {list(choices)}.")


def check_positive_int(name: str, value) -> None:
    """Raise unless ``value`` is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r} is not supported; expected an integer >= 1.")


def check_non_negative(name: str, value) -> None:
    """Raise unless every entry of ``value`` is a finite number >= 0."""
    tensor = torch.as_tensor(value, dtype=torch.float64)
    if not bool(torch.isfinite(tensor).all()) or bool((tensor < 0).any()):
        raise ValueError(f"{name}={value!r} is not supported; expected a finite value >= 0.")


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

    ``bounds`` is ``(low, high)``: numbers or tensors (one value per action dimension).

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
    low = torch.as_tensor(low, dtype=torch.get_default_dtype()) if not isinstance(low, Tensor) else low
    high = torch.as_tensor(high, dtype=low.dtype, device=low.device) if not isinstance(high, Tensor) else high
    if bool((low > high).any()):
        raise ValueError(f"{owner}: bounds={bounds!r} has a low bound above its high bound.")
    return low.clone(), high.clone()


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


#: ``(weight, bias, activation after it or None)`` of each layer of a plain MLP.
Layers = tuple[tuple[Tensor, Tensor, nn.Module | None], ...]

_PLAIN_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.GELU, nn.SiLU, nn.LeakyReLU)


def mlp_plan(module, *, scalar: bool = True) -> tuple[tuple[str, nn.Module | None], ...] | None:
    """The layers of a module that is a plain TorchRL MLP, or ``None`` for any other module.

    A plain MLP module is a :class:`~tensordict.nn.TensorDictModule` (or
    :class:`~torchrl.modules.ValueOperator`) around a :class:`~torchrl.modules.MLP` made of
    ``Linear`` layers and stateless activations, with one output (``scalar``: of size one).
    Its forward pass is then ``cat(inputs) -> linear -> act -> ... -> linear``, which the
    losses run directly on the stacked ensemble weights (one batched matmul per layer, no
    ``vmap``, no module swapping). Returns ``((layer name, activation after it or None), ...)``.
    """
    from torchrl.modules import MLP, ValueOperator

    if type(module) not in (TensorDictModule, ValueOperator) or type(module.module) is not MLP:
        return None
    mlp = module.module
    if len(module.out_keys) != 1 or not isinstance(mlp.out_features, int) or (scalar and mlp.out_features != 1):
        return None
    return _mlp_layers(mlp)


def tanh_actor_plan(actor, action_key: NestedKey):
    """``(mlp plan, bounds key prefix)`` for ``TensorDictSequential(MLP module, TanhModule)``.

    That is the deterministic actor of :func:`cc_torchrl.modules.make_deterministic_actor`;
    the losses then run it on raw tensors. ``None`` for any other actor.
    """
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import TanhModule

    if type(actor) is not TensorDictSequential or len(actor.module) != 2:
        return None
    body, head = actor.module
    plan = mlp_plan(body, scalar=False)
    if plan is None or type(head) is not TanhModule or head.clamp or not head.non_trivial:
        return None
    if list(head.in_keys) != list(body.out_keys) or list(head.out_keys) != [action_key]:
        return None
    key = action_key if isinstance(action_key, str) else "_".join(action_key)
    return plan, key


def _mlp_layers(mlp) -> tuple[tuple[str, nn.Module | None], ...] | None:
    plan = []
    for name, layer in mlp.named_children():
        if type(layer) is nn.Linear:
            plan.append([name, None])
        elif type(layer) in _PLAIN_ACTIVATIONS and plan and plan[-1][1] is None:
            plan[-1][1] = layer
        else:
            return None
    if not plan or plan[-1][1] is not None:
        return None
    return tuple((name, act) for name, act in plan)


def gaussian_actor_plan(actor, action_key: NestedKey):
    """``(mlp plan, NormalParamExtractor, probabilistic module)`` for the SAC actor shape.

    That is :func:`cc_torchrl.modules.make_tanh_normal_actor`'s ``ProbabilisticActor`` over
    ``Sequential(MLP, NormalParamExtractor)`` writing ``loc`` and ``scale``; the loss then
    computes ``loc`` and ``scale`` on raw tensors and builds the actor's own distribution
    class from them. ``None`` for any other actor.
    """
    from tensordict.nn import NormalParamExtractor
    from torchrl.modules import MLP, ProbabilisticActor

    if type(actor) is not ProbabilisticActor or len(actor.module) != 2:
        return None
    body, prob = actor.module
    seq = getattr(body, "module", None)
    if type(body) is not TensorDictModule or type(seq) is not nn.Sequential or len(seq) != 2:
        return None
    mlp, extractor = seq
    if type(mlp) is not MLP or type(extractor) is not NormalParamExtractor:
        return None
    plan = _mlp_layers(mlp)
    keys = ["loc", "scale"]
    if plan is None or list(body.out_keys) != keys or list(prob.in_keys) != keys:
        return None
    if list(prob.out_keys) != [action_key] or getattr(prob, "num_samples", None) is not None:
        return None
    return plan, extractor, prob


def mlp_layers(params: TensorDictBase, plan, prefix: tuple[str, ...]) -> Layers:
    """The ``(weight, bias, activation after it)`` of each layer of a :func:`mlp_plan`, read from ``params``."""
    return tuple(
        (params.get((*prefix, name, "weight")), params.get((*prefix, name, "bias")), act) for name, act in plan
    )


def mlp_forward(x: Tensor, layers: Layers, *, stacked: bool) -> Tensor:
    """Run the :func:`mlp_layers` of a plain MLP on raw tensors.

    ``x`` is ``[N, D]`` or, with ``stacked`` parameters (leading ensemble dimension ``E``),
    ``[N, D]`` (every member on the same input) or ``[E, N, D]``; the output is ``[N, out]``
    or ``[E, N, out]``.
    """
    for weight, bias, act in layers:
        if stacked:
            if x.dim() == 2:
                x = x.expand(weight.shape[0], *x.shape)
            x = torch.baddbmm(bias.unsqueeze(-2), x, weight.mT)
        else:
            x = torch.addmm(bias, x, weight.t())
        if type(act) is nn.ReLU:
            # in place: the matmul's output is not needed for its backward, and a fresh
            # tensor per layer costs more than the ReLU on SD3's 2 x 2 x K x B candidates
            x = torch.relu_(x)
        elif act is not None:
            x = act(x)
    return x


def cat_entries(tensordict: TensorDictBase, keys) -> Tensor:
    """The entries under ``keys`` concatenated on the last dimension (a single entry as it is)."""
    if len(keys) == 1:
        return tensordict.get(keys[0])
    return torch.cat([tensordict.get(key) for key in keys], -1)


def _functional(module: TensorDictModule, in_dims: tuple, randomness: str, pseudo: bool):
    """``vmap`` a tensordict module over a stack of parameters (and optionally inputs).

    TorchRL's own wrapper; ``pseudo`` (the losses' ``deactivate_vmap``) runs a Python loop
    over the members instead, for modules ``vmap`` cannot trace.
    """
    return _vmap_func(module, in_dims, randomness=randomness, pseudo_vmap=pseudo)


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
            (see :func:`resolve_bounds`), else ``None``.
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
        self._make_vmap()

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

    def _make_plans(self) -> None:
        """Recognise the module shapes that run on raw tensors (they depend on the keys)."""
        self.__dict__.pop("_cache_tensors", None)
        self._critic_plan = mlp_plan(self.critic)
        self._critic_reads_action = self.tensor_keys.action in self.critic.in_keys
        self._actor_plan = tanh_actor_plan(self.actor_network, self.tensor_keys.action)
        self._gaussian_plan = gaussian_actor_plan(self.actor_network, self.tensor_keys.action)

    def _make_vmap(self) -> None:
        self._make_plans()
        randomness = self.vmap_randomness
        critic = self.critic
        pseudo = self.deactivate_vmap
        self._critic_shared = _functional(critic, (None, 0), randomness, pseudo)
        self._critic_paired = _functional(critic, (0, 0), randomness, pseudo)
        if self.num_actor_nets is not None:
            self._actor_shared = _functional(self.actor_network, (None, 0), randomness, pseudo)

    def _tensors(self, params: TensorDictBase, what: str, build):
        """``build(params)``: the raw tensors a fast path reads from ``params``, looked up once.

        The tensors are the parameters themselves, which optimizers and target updaters move
        in place (and values derived from constant buffers, such as the centre of the action
        bounds), so the lookup is kept per parameter collection (``what`` names the use). The
        cache is a TorchRL ``_cache`` entry: ``.to()`` and the like drop it, and so do
        :meth:`load_state_dict` and a change of keys.
        """
        if torch.compiler.is_compiling():  # a traced graph holds the tensors itself
            return build(params)
        cache = self.__dict__.get("_cache_tensors")
        if cache is None:
            cache = self.__dict__["_cache_tensors"] = {}
        key = (id(params), what)
        hit = cache.get(key)
        if hit is not None and hit[0] is params:  # the entry holds params, so its id is not reused
            return hit[1]
        if len(cache) >= 32:  # collections made afresh on every call would otherwise pile up
            cache.clear()
        value = build(params)
        cache[key] = (params, value)
        return value

    def _critic_layers(self, params: TensorDictBase):
        return self._tensors(params, "critic", lambda p: mlp_layers(p, self._critic_plan, ("module",)))

    def load_state_dict(self, state_dict, *args, **kwargs):  # noqa: D102 (nn.Module's)
        out = super().load_state_dict(state_dict, *args, **kwargs)
        self._erase_cache()  # ``assign=True`` replaces the tensors the fast paths hold
        return out

    def set_vmap_randomness(self, value) -> None:  # noqa: D102 (documented in TorchRL)
        super().set_vmap_randomness(value)
        self._make_vmap()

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
        view is made once (and dropped by ``.to()`` and the like, with TorchRL's caches).
        """
        if torch.compiler.is_compiling():
            return self.critic_params.detach()
        frozen = self.__dict__.get("_cache_frozen_critic_params")
        if frozen is None:
            # ``.data``, not ``.detach()``: a locked tensordict keeps its ``detach()`` result, which
            # would outlive a ``.double()`` or ``.to(device)`` of the loss
            frozen = self.__dict__["_cache_frozen_critic_params"] = self.critic_params.data
        return frozen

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
        # the loss keeps no target copy; the view is kept, as a cache entry ``.to()`` drops
        if torch.compiler.is_compiling():
            return getattr(self, f"target_{name}_params")
        key = f"_cache_target_{name}"
        params = self.__dict__.get(key)
        if params is None:
            params = getattr(self, f"target_{name}_params")
            if not getattr(params, "uninitialized_keys", None):
                self.__dict__[key] = params
        return params

    # -- keys --------------------------------------------------------------------------------

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._value_estimator_keys())
        self._in_keys = None
        if hasattr(self, "_critic_plan"):
            self._make_plans()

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
        :class:`~torchrl.objectives.value.TD0Estimator`'s.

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
        ``r + gamma (1 - terminated) V(s')``; any other estimator (TD(1), TD(lambda), a TD(0)
        with options) gets the next-state value under its value key and computes the target
        itself, with the leading dimensions in front of the batch.
        """
        estimator = self.value_estimator
        batch = tensordict.batch_size
        keys = self.tensor_keys
        if type(estimator) is TD0Estimator and not estimator.average_rewards:
            reward = tensordict.get(("next", keys.reward)).reshape(batch)
            terminated = tensordict.get(("next", keys.terminated)).reshape(batch)
            return F.td0_target(reward, terminated, next_value, estimator.gamma)
        lead = next_value.shape[: next_value.dim() - len(batch)]
        entries = {}
        for key in (keys.reward, keys.done, keys.terminated):
            value = tensordict.get(("next", key), None)
            if value is None and key == keys.done:  # a batch without done flags: only terminations cut
                value = tensordict.get(("next", keys.terminated))
            entries[unravel_key(("next", key))] = value.expand(*lead, *value.shape)
        reward = entries[unravel_key(("next", keys.reward))]
        entries[unravel_key(("next", estimator.tensor_keys.value))] = next_value.reshape(reward.shape)
        inputs = TensorDict(entries, batch_size=[*lead, *batch], device=next_value.device)
        return estimator.value_estimate(inputs).reshape(next_value.shape)

    def _act(self, tensordict: TensorDictBase, params: TensorDictBase, *, stacked: bool = False) -> Tensor:
        """The action of the actor with ``params`` on the actor's inputs of ``tensordict``.

        With ``stacked`` parameters (SD3's two actors) the result has the actor dimension in
        front: ``[P, *batch, A]``.
        """
        if self._actor_plan is not None:
            layers, mid, half = self._tensors(params, "actor", self._actor_tensors)
            x = cat_entries(tensordict, self.actor_network.in_keys)
            flat = x.reshape(-1, x.shape[-1])
            pre = mlp_forward(flat, layers, stacked=stacked)
            action = torch.addcmul(mid, half, pre.tanh())  # low + (high - low) (tanh + 1) / 2
            return action.reshape(*action.shape[:-2], *x.shape[:-1], action.shape[-1])
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        if stacked:
            return self._actor_shared(td, params).get(self.tensor_keys.action)
        with params.to_module(self.actor_network, preserve_module_state=False):
            return self.actor_network(td).get(self.tensor_keys.action)

    def _actor_tensors(self, params: TensorDictBase):
        """The actor's layers and the centre and half-width of its bounds (stacked: ``[P, 1, A]``)."""
        plan, key = self._actor_plan
        low, high = params.get(("module", "1", f"{key}_low")), params.get(("module", "1", f"{key}_high"))
        if low.dim() > 1:
            low, high = low.unsqueeze(-2), high.unsqueeze(-2)
        return mlp_layers(params, plan, ("module", "0", "module")), (high + low) / 2, (high - low) / 2

    def _with_action(self, tensordict: TensorDictBase, action: Tensor, *, leading: int = 0) -> TensorDictBase:
        """The critic's inputs from ``tensordict``, with ``action`` in place of the batch's.

        ``action`` may carry ``leading`` dimensions in front of the batch (one per stacked
        actor) and extra dimensions between the batch and the action dimension (SD3's
        candidates); the other inputs are expanded to match, without copies.
        """
        action_key = self.tensor_keys.action
        td = tensordict.select(*(k for k in self.critic.in_keys if k != action_key), strict=False)
        batch = td.batch_size
        lead = action.shape[:leading]
        extra = action.shape[leading + len(batch) : -1]
        if lead or extra:
            td = td.reshape(*([1] * leading), *batch, *([1] * len(extra))).expand(*lead, *batch, *extra)
        td.set(action_key, action)
        return td

    def _next_inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The next-state entries the actor and critics read.

        The batch's own ``"next"`` entry: the fast paths only read from it, and the module
        paths select their inputs into a new tensordict before they write.
        """
        return tensordict.get("next")

    def _critic_input(self, tensordict: TensorDictBase, action: Tensor | None, leading: int) -> Tensor:
        """The critic's inputs concatenated (the plain-MLP path), ``action`` in place of the batch's.

        The other inputs are broadcast to ``action``'s leading and extra dimensions, as in
        :meth:`_with_action`; the concatenation is the one copy.
        """
        keys = self.critic.in_keys
        if action is None:
            return cat_entries(tensordict, keys)
        action_key, batch, shape = self.tensor_keys.action, tensordict.batch_size, action.shape[:-1]
        parts = []
        for key in keys:
            if key == action_key:
                parts.append(action)
                continue
            value = tensordict.get(key)
            if value.shape[:-1] != shape:
                extra = len(shape) - leading - len(batch)
                value = value.reshape(*([1] * leading), *batch, *([1] * extra), value.shape[-1])
                value = value.expand(*shape, value.shape[-1])
            parts.append(value)
        return torch.cat(parts, -1)

    def _q_values(
        self,
        tensordict: TensorDictBase,
        params: TensorDictBase,
        *,
        paired: bool = False,
        action: Tensor | None = None,
        leading: int = 0,
        detach: bool = False,
    ) -> Tensor:
        """Q values of the critic ensemble, ``[E, *batch]``.

        With ``paired=False`` every critic scores the same input; with ``paired=True`` the
        input carries the ensemble dimension in front and critic ``e`` scores slice ``e``.
        With ``action``, the critics score it in place of the batch's action (see
        :meth:`_with_action` for ``leading``). With ``detach``, the inputs are cut from any
        graph they carry (the critic loss trains the critics only, even when the batch's
        action came from the actor).
        """
        if self._critic_plan is not None:
            if action is not None and not paired and self.stacked_critic and self._critic_reads_action:
                extra = action.dim() - 1 - leading - len(tensordict.batch_size)
                if extra > 0:  # SD3's candidates: many actions per state
                    return self._mlp_q_values_per_state(tensordict, action, params, leading, extra)
            x = self._critic_input(tensordict, action, leading)
            return self._mlp_q_values(x.detach() if detach else x, params, paired=paired)
        if action is not None:
            tensordict = self._with_action(tensordict, action, leading=leading)
        td = tensordict.select(*self.critic.in_keys, strict=False)
        if detach:
            td = td.detach()
        if not self.stacked_critic:
            return self._critic_member_values(td, params).unsqueeze(0)
        call = self._critic_paired if paired else self._critic_shared
        return call(td, params).get(self.tensor_keys.state_action_value).squeeze(-1)

    def _mlp_q_values(self, x: Tensor, params: TensorDictBase, *, paired: bool) -> Tensor:
        """:meth:`_q_values` for a plain MLP critic (:func:`mlp_plan`) on its input ``x``: batched matmuls."""
        if not self.stacked_critic:
            flat = x.reshape(-1, x.shape[-1])
            return mlp_forward(flat, self._critic_layers(params), stacked=False).reshape(1, *x.shape[:-1])
        lead = x.shape[1:-1] if paired else x.shape[:-1]
        x = x.reshape(x.shape[0], -1, x.shape[-1]) if paired else x.reshape(-1, x.shape[-1])
        return mlp_forward(x, self._critic_layers(params), stacked=True).reshape(-1, *lead)

    def _mlp_q_values_per_state(
        self, tensordict: TensorDictBase, action: Tensor, params: TensorDictBase, leading: int, extra: int
    ) -> Tensor:
        """:meth:`_q_values` of many actions per state, the state part of the first layer once per state.

        ``W [s, a] + b = (W_s s + b) + W_a a``: the state part is computed for the batch and
        broadcast over the ``leading`` and ``extra`` dimensions of ``action``, so the first
        layer's matmul is only as wide as the action, not the whole input.
        """
        layers = self._critic_layers(params)
        (weight, bias, act), rest = layers[0], layers[1:]
        action_key, batch = self.tensor_keys.action, tensordict.batch_size
        states, columns, offset = [], None, 0
        for key in self.critic.in_keys:
            if key == action_key:
                columns = slice(offset, offset + action.shape[-1])
                offset += action.shape[-1]
                continue
            value = tensordict.get(key)
            states.append(value.reshape(-1, value.shape[-1]))
            offset += value.shape[-1]
        w_action = weight[..., columns]
        w_state = torch.cat([weight[..., : columns.start], weight[..., columns.stop :]], -1)
        state = torch.cat(states, -1) if len(states) > 1 else states[0]
        members, width = weight.shape[0], weight.shape[1]
        state_part = torch.baddbmm(bias.unsqueeze(-2), state.expand(members, *state.shape), w_state.mT)
        flat = action.reshape(-1, action.shape[-1]).expand(members, -1, -1)
        x = torch.bmm(flat, w_action.mT).view(members, *action.shape[:-1], width)
        x = x.add_(state_part.view(members, *([1] * leading), *batch, *([1] * extra), width))
        if type(act) is nn.ReLU:
            x = torch.relu_(x)
        elif act is not None:
            x = act(x)
        out = mlp_forward(x.view(members, -1, width), rest, stacked=True)
        return out.reshape(members, *action.shape[:-1])

    def _critic_member_values(
        self, tensordict: TensorDictBase, params: TensorDictBase, member: int = 0, *, action: Tensor | None = None
    ) -> Tensor:
        """Q values of one ensemble member, ``[*batch]`` (``action`` as in :meth:`_q_values`)."""
        if self._critic_plan is not None:
            layers = self._critic_layers(params)
            if self.stacked_critic:
                layers = tuple((weight[member], bias[member], act) for weight, bias, act in layers)
            x = self._critic_input(tensordict, action, 0)
            out = mlp_forward(x.reshape(-1, x.shape[-1]), layers, stacked=False)
            return out.reshape(x.shape[:-1])
        if action is not None:
            tensordict = self._with_action(tensordict, action)
        if self.stacked_critic:
            params = params[member]
        td = tensordict.select(*self.critic.in_keys, strict=False)
        with params.to_module(self.critic, preserve_module_state=False):
            return self.critic(td).get(self.tensor_keys.state_action_value).squeeze(-1)

    def _critic_loss(
        self, tensordict: TensorDictBase, pred: Tensor, target: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Distance between each critic and its target, summed over the ensemble.

        Writes ``|Q - y|`` (the largest over the ensemble) into ``tensordict`` under the
        priority key, and weights the reduction by the importance weights when present.

        Returns:
            ``(loss, td_error)``.
        """
        target = target.expand_as(pred)
        delta = pred - target
        if self.loss_function == "l2":
            per_sample = delta.square().sum(0)  # what mse_loss computes, with delta reused
        else:
            per_sample = distance_loss(pred, target, loss_function=self.loss_function).sum(0)
        td_error = delta.detach().abs().amax(0)
        tensordict.set(self.tensor_keys.priority, td_error)
        return self._reduce(per_sample, tensordict), td_error

    def _reduce(self, loss: Tensor, tensordict: TensorDictBase) -> Tensor:
        weights = self._maybe_get_priority_weight(tensordict)
        return self._reduce_loss(loss, tensordict=tensordict, weights=weights)

    @staticmethod
    @torch.no_grad()
    def _critic_diagnostics(pred: Tensor, target: Tensor, td_error: Tensor) -> dict[str, Tensor]:
        """Detached summaries of the critic ensemble (DESIGN.md section 4)."""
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
