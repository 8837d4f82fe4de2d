"""The evaluation engine: how the losses run their actors and critics.

Each loss holds its networks as TorchRL functional parameters (the modules themselves carry
none). What runs them is here, in three small objects:

* :class:`CriticEnsemble` answers ``q(...)`` (every critic, ``[E, *batch]``) and
  ``member(...)`` (one critic, ``[*batch]``);
* :class:`DeterministicActor` answers ``act(...)``;
* :class:`StochasticActor` answers ``sample(...)`` (a reparameterized action and its
  log-probability).

Each chooses its path once, at construction. A module of a shape it recognises (a plain
TorchRL :class:`~torchrl.modules.MLP`, see :func:`mlp_plan`, and the actor shapes around one)
runs on raw tensors: one (batched) matmul per layer, with no tensordict, no ``vmap`` and no
module swapping. Any other module runs through TorchRL's own machinery (``to_module`` and
``vmap`` over the stacked parameters), as TorchRL's losses run it. The two paths compute the
same function; the tests hold every loss to both. Each object says which path it took, and
for the module path why, in its ``path`` (a loss gathers them in ``network_paths``).

The objects keep no state of their own beyond the module's shape. ``prepare(params)`` gives
what a path runs on -- the raw tensors read from a parameter collection (the fast path), or
the collection itself (the module path) -- and every call takes either that prepared form or
the collection. A loss keeps the objects and the prepared forms of its parameter collections
as entries of its TorchRL cache (``_cache``), so that whatever erases that cache (``.to()``,
``load_state_dict``, ``set_keys``, ``set_vmap_randomness``) drops them all.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, set_composite_lp_aggregate
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives.utils import _vmap_func

from cc_torchrl.objectives import functional as F

__all__ = [
    "CriticEnsemble",
    "DeterministicActor",
    "StochasticActor",
    "mlp_plan",
    "mlp_layers",
    "mlp_forward",
    "cat_entries",
]

#: ``(weight, bias, activation after it or None)`` of each layer of a plain MLP.
Layers = tuple[tuple[Tensor, Tensor, nn.Module | None], ...]
#: ``((layer name, activation after it or None), ...)`` of a plain MLP.
Plan = tuple[tuple[str, nn.Module | None], ...]

_PLAIN_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.GELU, nn.SiLU, nn.LeakyReLU)

#: :attr:`CriticEnsemble.path` and the actors' ``path`` on the fast path.
RAW_TENSORS = "raw tensors"
#: The start of their ``path`` on the module path (the reason follows).
MODULES = "TensorDict modules"


# -- recognising module shapes ------------------------------------------------------------


class _Unrecognised(Exception):
    """Why a module is not one of the shapes the raw-tensor path runs (its message)."""


def _expect(condition: bool, reason: str) -> None:
    if not condition:
        raise _Unrecognised(reason)


def _recognise(match, *args):
    """``(match(*args), None)``, or ``(None, reason)`` where the module is not of that shape."""
    try:
        return match(*args), None
    except _Unrecognised as err:
        return None, str(err)


def _name(obj) -> str:
    return type(obj).__name__


def _mlp_layers(mlp) -> Plan:
    plan = []
    accepted = ", ".join(t.__name__ for t in _PLAIN_ACTIVATIONS)
    for name, layer in mlp.named_children():
        if type(layer) is nn.Linear:
            plan.append([name, None])
            continue
        _expect(
            type(layer) in _PLAIN_ACTIVATIONS,
            f"its MLP's layer {name} is a {_name(layer)} (the raw-tensor path runs Linear layers, "
            f"each followed by at most one of {accepted})",
        )
        _expect(bool(plan) and plan[-1][1] is None, f"its MLP's layer {name} ({_name(layer)}) follows no Linear layer")
        plan[-1][1] = layer
    _expect(bool(plan), "its MLP has no layers")
    _expect(plan[-1][1] is None, "its MLP ends with an activation")
    return tuple((name, act) for name, act in plan)


def mlp_plan(module, *, scalar: bool = True) -> Plan | None:
    """The layers of a module that is a plain TorchRL MLP, or ``None`` for any other module.

    A plain MLP module is a :class:`~tensordict.nn.TensorDictModule` (or
    :class:`~torchrl.modules.ValueOperator`) around a :class:`~torchrl.modules.MLP` made of
    ``Linear`` layers and stateless activations, with one output (``scalar``: of size one).
    Its forward pass is then ``cat(inputs) -> linear -> act -> ... -> linear``.

    Examples:
        >>> from torchrl.modules import MLP, ValueOperator
        >>> critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
        >>> [name for name, _ in mlp_plan(critic)]
        ['0', '2']
        >>> mlp_plan(ValueOperator(nn.Linear(5, 1), in_keys=["observation", "action"])) is None
        True
    """
    return _recognise(_mlp_module, module, scalar)[0]


def _mlp_module(module, scalar: bool) -> Plan:
    from torchrl.modules import MLP, ValueOperator

    _expect(
        type(module) in (TensorDictModule, ValueOperator),
        f"it is a {_name(module)}, not a TensorDictModule or ValueOperator (exactly) around a torchrl MLP",
    )
    mlp = module.module
    _expect(type(mlp) is MLP, f"its module is a {_name(mlp)}, not a torchrl MLP (exactly)")
    _expect(len(module.out_keys) == 1, f"it writes {len(module.out_keys)} entries, not one")
    _expect(isinstance(mlp.out_features, int), "its MLP's out_features is not a single size")
    _expect(not scalar or mlp.out_features == 1, f"its MLP has {mlp.out_features} outputs, not one")
    return _mlp_layers(mlp)


def _deterministic_actor(actor, action_key: NestedKey):
    """The shape of a deterministic actor the raw-tensor path runs: one of the two below."""
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import Actor

    if type(actor) is TensorDictSequential:
        return _bounded_tanh_actor(actor, action_key)
    _expect(
        type(actor) in (TensorDictModule, Actor),
        f"it is a {_name(actor)}, not make_deterministic_actor's TensorDictSequential(MLP module, TanhModule) "
        "nor a TensorDictModule(nn.Sequential(MLP, nn.Tanh()))",
    )
    return _plain_tanh_actor(actor, action_key)


def _bounded_tanh_actor(actor, action_key: NestedKey):
    """``TensorDictSequential(MLP module, TanhModule)``: :func:`cc_torchrl.modules.make_deterministic_actor`.

    Returns ``(plan, layer prefix, bounds key prefix)``.
    """
    from torchrl.modules import TanhModule

    _expect(len(actor.module) == 2, f"its TensorDictSequential holds {len(actor.module)} modules, not (MLP module, TanhModule)")
    body, head = actor.module
    plan = _mlp_module(body, False)
    _expect(type(head) is TanhModule, f"its second module is a {_name(head)}, not a TanhModule")
    _expect(not head.clamp and bool(head.non_trivial), "its TanhModule clamps, or has no bounds other than -1 and 1")
    _expect(
        list(head.in_keys) == list(body.out_keys) and list(head.out_keys) == [action_key],
        "its TanhModule does not read the MLP's output, or does not write the action",
    )
    key = action_key if isinstance(action_key, str) else "_".join(action_key)
    return plan, ("module", "0", "module"), key


def _plain_tanh_actor(actor, action_key: NestedKey):
    """``TensorDictModule(nn.Sequential(MLP, nn.Tanh()))`` (or TorchRL's ``Actor`` around it): ``tanh`` of an MLP.

    The deterministic actor TorchRL's examples build. Returns ``(plan, layer prefix, None)``.
    """
    from torchrl.modules import MLP

    _expect(list(actor.out_keys) == [action_key], f"it writes {list(actor.out_keys)}, not the action alone")
    seq = actor.module
    _expect(
        type(seq) is nn.Sequential and len(seq) == 2 and type(seq[0]) is MLP and type(seq[1]) is nn.Tanh,
        f"its module is a {_name(seq)}, not nn.Sequential(MLP, nn.Tanh()) (exactly)",
    )
    return _mlp_layers(seq[0]), ("module", "0"), None


def _gaussian_actor(actor, action_key: NestedKey):
    """``(plan, NormalParamExtractor, probabilistic module)`` for the SAC actor shape.

    That is a ``ProbabilisticActor`` over ``TensorDictModule(nn.Sequential(MLP,
    NormalParamExtractor))`` writing ``loc`` and ``scale``: the actor of
    :func:`cc_torchrl.modules.make_tanh_normal_actor` and of TorchRL's SAC examples.
    """
    from tensordict.nn import NormalParamExtractor
    from torchrl.modules import MLP, ProbabilisticActor

    shape = "ProbabilisticActor(TensorDictModule(nn.Sequential(MLP, NormalParamExtractor)))"
    _expect(type(actor) is ProbabilisticActor, f"it is a {_name(actor)}, not a {shape}")
    _expect(len(actor.module) == 2, f"its ProbabilisticActor holds {len(actor.module)} modules, not a {shape}")
    body, prob = actor.module
    seq = getattr(body, "module", None)
    _expect(
        type(body) is TensorDictModule and type(seq) is nn.Sequential and len(seq) == 2,
        f"its first module is a {_name(body)} around a {_name(seq)}, not a {shape}",
    )
    mlp, extractor = seq
    _expect(type(mlp) is MLP, f"its network starts with a {_name(mlp)}, not a torchrl MLP (exactly)")
    _expect(type(extractor) is NormalParamExtractor, f"its network ends with a {_name(extractor)}, not a NormalParamExtractor")
    plan = _mlp_layers(mlp)
    keys = ["loc", "scale"]
    _expect(list(body.out_keys) == keys and list(prob.in_keys) == keys, "its distribution is not built from loc and scale")
    _expect(list(prob.out_keys) == [action_key], f"it writes {list(prob.out_keys)}, not the action alone")
    _expect(getattr(prob, "num_samples", None) is None, "it draws several samples per call")
    return plan, extractor, prob


#: The options of a :class:`~torchrl.modules.TanhNormal` that :func:`tanh_normal_bounds` takes,
#: TorchRL's defaults (``event_dims`` may also be ``1``, which is what ``None`` means for an action).
TANH_NORMAL_DEFAULTS = {"tanh_loc": False, "safe_tanh": True, "event_dims": None}


def tanh_normal_bounds(prob, owner: str) -> tuple:
    """The ``(low, high)`` of a probabilistic module drawing from TorchRL's TanhNormal, as given.

    The distributions that the SAC loss's raw-tensor draw
    (:func:`~cc_torchrl.objectives.functional.tanh_normal_rsample`) and
    :meth:`TanhNormalSampler.from_actor <cc_torchrl.modules.TanhNormalSampler.from_actor>`
    reproduce: ``prob.distribution_class`` is :class:`~torchrl.modules.TanhNormal` itself and
    its ``distribution_kwargs`` hold nothing but

    * ``low`` and ``high``, numbers or tensors (TanhNormal's ``-1`` and ``1`` where absent;
      TanhNormal has no ``min`` and ``max``);
    * ``tanh_loc=False``, ``safe_tanh=True`` and ``event_dims=None`` or ``1`` (TorchRL's
      defaults: the location as it is, the tanh clamped, the log-probability summed over the
      action's dimension);
    * ``upscale``, which only ``tanh_loc=True`` reads.

    Raises:
        ValueError: naming ``owner``, the distribution class or keyword arguments, and what
            was expected, for any other distribution.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from cc_torchrl.modules import make_tanh_normal_actor
        >>> actor = make_tanh_normal_actor(3, Bounded(-torch.ones(2), 2 * torch.ones(2), (2,)), hidden_sizes=(4,))
        >>> tanh_normal_bounds(actor.module[1], "example")
        (tensor([-1., -1.]), tensor([2., 2.]))
    """
    from torchrl.modules import TanhNormal

    if prob.distribution_class is not TanhNormal:
        raise ValueError(f"{owner}: the actor's distribution_class={prob.distribution_class.__name__} is not "
                         "supported; expected torchrl.modules.TanhNormal.")
    kwargs = dict(prob.distribution_kwargs)
    low, high = kwargs.pop("low", -1.0), kwargs.pop("high", 1.0)
    kwargs.pop("upscale", None)
    event_dims = kwargs.pop("event_dims", None)
    options = {k: kwargs.pop(k, v) for k, v in TANH_NORMAL_DEFAULTS.items() if k != "event_dims"}
    if kwargs or any(options[k] != TANH_NORMAL_DEFAULTS[k] for k in options) or event_dims not in (None, 1):
        raise ValueError(f"{owner}: the actor's distribution_kwargs={prob.distribution_kwargs!r} are not "
                         f"supported; expected only low, high and the defaults {TANH_NORMAL_DEFAULTS} "
                         "(event_dims None or 1; upscale, unread without tanh_loc).")
    return low, high


def _tanh_normal_bounds(prob, device, dtype) -> tuple | None:
    """``(mid, half)`` for :func:`~cc_torchrl.objectives.functional.tanh_normal_rsample`.

    ``(None, None)`` for bounds of +-1; ``None`` where the actor's distribution is not one
    that :func:`tanh_normal_bounds` takes (it is then built as usual).
    """
    try:
        low, high = tanh_normal_bounds(prob, "StochasticActor")
    except ValueError:
        return None
    low, high = torch.as_tensor(low, device=device, dtype=dtype), torch.as_tensor(high, device=device, dtype=dtype)
    if bool((low == -1).all()) and bool((high == 1).all()):
        return None, None
    return (high + low) / 2, (high - low) / 2


# -- raw-tensor evaluation ------------------------------------------------------------------


def mlp_layers(params: TensorDictBase, plan: Plan, prefix: tuple[str, ...]) -> Layers:
    """The ``(weight, bias, activation after it)`` of each layer of a :func:`mlp_plan`, read from ``params``."""
    return tuple(
        (params.get((*prefix, name, "weight")), params.get((*prefix, name, "bias")), act) for name, act in plan
    )


def mlp_forward(x: Tensor, layers: Layers, *, stacked: bool) -> Tensor:
    """Run the :func:`mlp_layers` of a plain MLP on raw tensors.

    ``x`` is ``[N, D]`` or, with ``stacked`` parameters (leading ensemble dimension ``E``),
    ``[N, D]`` (every member on the same input) or ``[E, N, D]``; the output is ``[N, out]``
    or ``[E, N, out]``.

    Examples:
        >>> w, b = torch.ones(3, 2), torch.zeros(3)
        >>> mlp_forward(torch.ones(4, 2), ((w, b, nn.ReLU()),), stacked=False).shape
        torch.Size([4, 3])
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


def _path(fast: bool, reason: str | None) -> str:
    if fast:
        return RAW_TENSORS
    return MODULES if reason is None else f"{MODULES}: {reason}"


def cat_entries(tensordict: TensorDictBase, keys) -> Tensor:
    """The entries under ``keys`` concatenated on the last dimension (a single entry as it is)."""
    if len(keys) == 1:
        return tensordict.get(keys[0])
    return torch.cat([tensordict.get(key) for key in keys], -1)


# -- the critics ----------------------------------------------------------------------------


class CriticEnsemble:
    """The loss's critics as one object: ``q`` for every member, ``member`` for one.

    Args:
        module: the (parameter-free) critic module the loss holds.
        action_key: the action entry the critics read.
        value_key: the critics' output entry.
        stacked: whether the parameters carry the ensemble dimension in front.
        randomness: the loss's ``vmap_randomness``.
        pseudo_vmap: loop over the members instead of ``vmap`` (``deactivate_vmap``).
    """

    def __init__(
        self,
        module: TensorDictModule,
        *,
        action_key: NestedKey,
        value_key: NestedKey,
        stacked: bool,
        randomness: str,
        pseudo_vmap: bool,
    ) -> None:
        self.module, self.action_key, self.value_key, self.stacked = module, action_key, value_key, stacked
        self.in_keys = list(module.in_keys)
        self.plan, self.reason = _recognise(_mlp_module, module, True)
        #: whether the critics run on raw tensors (a plain MLP critic)
        self.fast = self.plan is not None
        self.reads_action = action_key in self.in_keys
        if stacked:  # the generic path's calls (also kept on the fast path: building them costs nothing)
            self._shared = _vmap_func(module, (None, 0), randomness=randomness, pseudo_vmap=pseudo_vmap)
            self._paired = _vmap_func(module, (0, 0), randomness=randomness, pseudo_vmap=pseudo_vmap)

    @property
    def path(self) -> str:
        """``"raw tensors"``, or ``"TensorDict modules: <why the critic is not of a shape the raw path runs>"``."""
        return _path(self.fast, self.reason)

    def prepare(self, params: TensorDictBase) -> Layers | TensorDictBase:
        """What the critics run on: the :meth:`layers` of ``params`` on the fast path, else ``params``."""
        return mlp_layers(params, self.plan, ("module",)) if self.fast else params

    def layers(self, params: TensorDictBase | Layers) -> Layers:
        """The raw ``(weight, bias, activation)`` of each layer (fast path only); a prepared form as it is."""
        return params if type(params) is tuple else mlp_layers(params, self.plan, ("module",))

    def q(
        self,
        tensordict: TensorDictBase,
        params: TensorDictBase,
        *,
        action: Tensor | None = None,
        leading: int = 0,
        paired: bool = False,
        detach_inputs: bool = False,
    ) -> Tensor:
        """Q values of every critic, ``[E, *batch]`` (``E = 1`` for an unstacked critic).

        With ``paired=False`` every critic scores the same input; with ``paired=True`` the
        input carries the ensemble dimension in front and critic ``e`` scores slice ``e``.
        With ``action``, the critics score it in place of the batch's action: it may carry
        ``leading`` dimensions in front of the batch and extra ones between the batch and the
        action dimension (SD3's candidates); the other inputs are broadcast to it. With
        ``detach_inputs``, the inputs (not the Q values) are cut from any graph they carry: the
        critic loss trains the critics only, even when the batch's action came from the actor.
        """
        if self.fast:
            if action is not None and not paired and self.stacked and self.reads_action:
                extra = action.dim() - 1 - leading - len(tensordict.batch_size)
                if extra > 0:  # SD3's candidates: many actions per state
                    return self._q_per_state(tensordict, action, params, leading, extra)
            x = self._input(tensordict, action, leading)
            return self._q_raw(x.detach() if detach_inputs else x, params, paired=paired)
        td = self._inputs(tensordict, action, leading)
        if detach_inputs:
            td = td.detach()
        if not self.stacked:
            return self._module_member(td, params).unsqueeze(0)
        call = self._paired if paired else self._shared
        return call(td, params).get(self.value_key).squeeze(-1)

    def member(
        self, tensordict: TensorDictBase, params: TensorDictBase, index: int = 0, *, action: Tensor | None = None
    ) -> Tensor:
        """Q values of critic ``index`` alone, ``[*batch]`` (``action`` as in :meth:`q`)."""
        if self.fast:
            layers = self.layers(params)
            if self.stacked:
                layers = tuple((weight[index], bias[index], act) for weight, bias, act in layers)
            x = self._input(tensordict, action, 0)
            return mlp_forward(x.reshape(-1, x.shape[-1]), layers, stacked=False).reshape(x.shape[:-1])
        td = self._inputs(tensordict, action, 0)
        return self._module_member(td, params[index] if self.stacked else params)

    # the generic path

    def _inputs(self, tensordict: TensorDictBase, action: Tensor | None, leading: int) -> TensorDictBase:
        """The critics' input entries, ``action`` in place of the batch's (other inputs expanded, no copies)."""
        if action is None:
            return tensordict.select(*self.in_keys, strict=False)
        td = tensordict.select(*(k for k in self.in_keys if k != self.action_key), strict=False)
        batch = td.batch_size
        lead = action.shape[:leading]
        extra = action.shape[leading + len(batch) : -1]
        if lead or extra:
            td = td.reshape(*([1] * leading), *batch, *([1] * len(extra))).expand(*lead, *batch, *extra)
        td.set(self.action_key, action)
        return td

    def _module_member(self, td: TensorDictBase, params: TensorDictBase) -> Tensor:
        with params.to_module(self.module, preserve_module_state=False):
            return self.module(td).get(self.value_key).squeeze(-1)

    # the raw-tensor path

    def _input(self, tensordict: TensorDictBase, action: Tensor | None, leading: int) -> Tensor:
        """The critics' inputs concatenated, ``action`` in place of the batch's, the others broadcast to it."""
        if action is None:
            return cat_entries(tensordict, self.in_keys)
        batch, shape = tensordict.batch_size, action.shape[:-1]
        parts = []
        for key in self.in_keys:
            if key == self.action_key:
                parts.append(action)
                continue
            value = tensordict.get(key)
            if value.shape[:-1] != shape:
                extra = len(shape) - leading - len(batch)
                value = value.reshape(*([1] * leading), *batch, *([1] * extra), value.shape[-1])
                value = value.expand(*shape, value.shape[-1])
            parts.append(value)
        return torch.cat(parts, -1)

    def _q_raw(self, x: Tensor, params: TensorDictBase, *, paired: bool) -> Tensor:
        if not self.stacked:
            flat = x.reshape(-1, x.shape[-1])
            return mlp_forward(flat, self.layers(params), stacked=False).reshape(1, *x.shape[:-1])
        lead = x.shape[1:-1] if paired else x.shape[:-1]
        x = x.reshape(x.shape[0], -1, x.shape[-1]) if paired else x.reshape(-1, x.shape[-1])
        return mlp_forward(x, self.layers(params), stacked=True).reshape(-1, *lead)

    #: Candidate rows scored per block when SD3 scores many actions per state (``None``: all
    #: at once). A block's activations stay in the processor's caches
    #: (``benchmarks.update_throughput``'s ``unblocked`` column times one pass).
    rows_per_block: int | None = 2048

    def _q_per_state(
        self, tensordict: TensorDictBase, action: Tensor, params: TensorDictBase, leading: int, extra: int
    ) -> Tensor:
        """:meth:`q` of many actions per state, the state part of the first layer once per state.

        ``W [s, a] + b = (W_s s + b) + W_a a``: the state part is computed for the batch and
        broadcast over the ``leading`` and ``extra`` dimensions of ``action``, so the first
        layer's matmul is only as wide as the action, not the whole input. The candidates are
        scored in blocks of about :attr:`rows_per_block` rows, each block through every layer
        before the next.
        """
        layers = self.layers(params)
        (weight, bias, act), rest = layers[0], layers[1:]
        batch = tensordict.batch_size
        states, columns, offset = [], None, 0
        for key in self.in_keys:
            if key == self.action_key:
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
        # rows (lead, state, candidate): the state part is shared by the lead dims and the candidates
        lead, candidates = action.shape[:leading].numel(), action.shape[leading + len(batch) : -1].numel()
        states_n = state.shape[0]
        actions = action.reshape(lead, states_n, candidates, action.shape[-1])
        block = states_n if self.rows_per_block is None else max(1, self.rows_per_block // (lead * candidates))
        outs = []
        for start in range(0, states_n, block):
            chunk = actions[:, start : start + block]
            flat = chunk.reshape(-1, chunk.shape[-1]).expand(members, -1, -1)
            x = torch.bmm(flat, w_action.mT).view(members, lead, chunk.shape[1], candidates, width)
            x = x.add_(state_part[:, start : start + block].view(members, 1, -1, 1, width))
            if type(act) is nn.ReLU:
                x = torch.relu_(x)
            elif act is not None:
                x = act(x)
            outs.append(mlp_forward(x.view(members, -1, width), rest, stacked=True).view(members, lead, -1, candidates))
        out = outs[0] if len(outs) == 1 else torch.cat(outs, 2)
        return out.reshape(members, *action.shape[:-1])


# -- the actors -----------------------------------------------------------------------------


class DeterministicActor:
    """A deterministic actor (or a stack of them): ``act`` gives the action.

    The raw-tensor path takes :func:`cc_torchrl.modules.make_deterministic_actor`'s bounded
    ``MLP -> TanhModule`` and TorchRL's ``TensorDictModule(nn.Sequential(MLP, nn.Tanh()))``.

    Args:
        module: the (parameter-free) actor module the loss holds.
        action_key: the action entry the actor writes.
        stacked: whether the parameters carry an actor dimension in front (SD3's two actors).
        randomness: the loss's ``vmap_randomness``.
        pseudo_vmap: loop over the actors instead of ``vmap`` (``deactivate_vmap``).
    """

    def __init__(
        self, module: TensorDictModule, *, action_key: NestedKey, stacked: bool, randomness: str, pseudo_vmap: bool
    ) -> None:
        self.module, self.action_key, self.stacked = module, action_key, stacked
        self.in_keys = list(module.in_keys)
        self.plan, self.reason = _recognise(_deterministic_actor, module, action_key)
        #: whether the actor runs on raw tensors
        self.fast = self.plan is not None
        if stacked:
            self._shared = _vmap_func(module, (None, 0), randomness=randomness, pseudo_vmap=pseudo_vmap)

    @property
    def path(self) -> str:
        """``"raw tensors"``, or ``"TensorDict modules: <why the actor is not of a shape the raw path runs>"``."""
        return _path(self.fast, self.reason)

    def prepare(self, params: TensorDictBase):
        """What the actor runs on: its layers and bounds read from ``params`` on the fast path, else ``params``."""
        return self._raw(params) if self.fast else params

    def _raw(self, params: TensorDictBase) -> tuple:
        """The layers and, for a bounded actor, the centre and half-width of its bounds (stacked: ``[P, 1, A]``)."""
        plan, prefix, bounds_key = self.plan
        layers = mlp_layers(params, plan, prefix)
        if bounds_key is None:
            return layers, None, None
        low = params.get(("module", "1", f"{bounds_key}_low"))
        high = params.get(("module", "1", f"{bounds_key}_high"))
        if self.stacked:  # [P] (one bound for every dimension) or [P, A], against [P, N, A]
            low, high = low.reshape(low.shape[0], 1, -1), high.reshape(high.shape[0], 1, -1)
        elif low.dim() > 1:
            low, high = low.unsqueeze(-2), high.unsqueeze(-2)
        return layers, (high + low) / 2, (high - low) / 2

    def act(self, tensordict: TensorDictBase, params: TensorDictBase) -> Tensor:
        """The action on the actor's inputs of ``tensordict``; stacked: ``[P, *batch, A]``.

        ``params`` is the actor's parameter collection or its prepared form (:meth:`prepare`).
        """
        if self.fast:
            layers, mid, half = params if type(params) is tuple else self._raw(params)
            x = cat_entries(tensordict, self.in_keys)
            pre = mlp_forward(x.reshape(-1, x.shape[-1]), layers, stacked=self.stacked)
            # a bounded actor: low + (high - low) (tanh + 1) / 2
            action = pre.tanh() if mid is None else torch.addcmul(mid, half, pre.tanh())
            return action.reshape(*action.shape[:-2], *x.shape[:-1], action.shape[-1])
        td = tensordict.select(*self.in_keys, strict=False)
        if self.stacked:
            return self._shared(td, params).get(self.action_key)
        with params.to_module(self.module, preserve_module_state=False):
            return self.module(td).get(self.action_key)


class StochasticActor:
    """A probabilistic actor sampled by reparameterization: ``sample`` gives the action and its log-probability.

    The raw-tensor path takes the tanh-normal ``ProbabilisticActor`` over ``Sequential(MLP,
    NormalParamExtractor)``: ``loc`` and ``scale`` on raw
    tensors, then :func:`~cc_torchrl.objectives.functional.tanh_normal_rsample` (TorchRL's
    ``TanhNormal`` as one function, with the same draw for one seed) or, for another
    distribution class, that class built from them. Any other actor (a composite
    distribution over several heads included) is sampled through its own ``get_dist``, the
    log-probabilities of a composite's heads summed as in TorchRL's ``SACLoss``.

    Args:
        module: the (parameter-free) actor module the loss holds.
        action_key: the action entry the actor writes.
        device, dtype: where the squashing bounds of the raw path live.
    """

    def __init__(self, module: TensorDictModule, *, action_key: NestedKey, device, dtype) -> None:
        self.module, self.action_key = module, action_key
        self.in_keys = list(module.in_keys)
        self.plan, self.reason = _recognise(_gaussian_actor, module, action_key)
        #: whether the actor's parameters of its distribution run on raw tensors
        self.fast = self.plan is not None
        self.tanh_normal, self.clamp_scale, self.mid, self.half = False, True, None, None
        if self.fast:
            from tensordict.nn.utils import biased_softplus

            _, extractor, prob = self.plan
            bounds = _tanh_normal_bounds(prob, device, dtype)
            self.tanh_normal = bounds is not None
            if bounds is not None:
                self.mid, self.half = bounds
            mapping = extractor.scale_mapping
            # softplus(x + b) + m >= m: the extractor's clamp at scale_lb <= m changes nothing
            self.clamp_scale = not (type(mapping) is biased_softplus and mapping.min_val >= extractor.scale_lb)

    @property
    def path(self) -> str:
        """``"raw tensors"``, or ``"TensorDict modules: <why the actor is not of a shape the raw path runs>"``."""
        return _path(self.fast, self.reason)

    def prepare(self, params: TensorDictBase) -> Layers | TensorDictBase:
        """What the actor runs on: the layers of its MLP read from ``params`` on the fast path, else ``params``."""
        return mlp_layers(params, self.plan[0], ("module", "0", "module", "0")) if self.fast else params

    def sample(self, tensordict: TensorDictBase, params: TensorDictBase) -> tuple[Tensor, Tensor, Tensor | None]:
        """A reparameterized action, its log-probability and the policy's scale (where it has one).

        ``params`` is the actor's parameter collection or its prepared form (:meth:`prepare`).
        """
        if not self.fast:
            td = tensordict.select(*self.in_keys, strict=False)
            with params.to_module(self.module, preserve_module_state=False):
                dist = self.module.get_dist(td)
            with set_composite_lp_aggregate(True):  # one log-probability over a composite's heads
                action, log_prob = rsample_and_log_prob(dist)
            return action, log_prob, getattr(dist, "scale", None)
        plan, extractor, prob = self.plan
        layers = params if type(params) is tuple else self.prepare(params)
        x = cat_entries(tensordict, self.in_keys)
        flat = x.dim() != 2
        out = mlp_forward(x.reshape(-1, x.shape[-1]) if flat else x, layers, stacked=False)
        loc, raw = out.chunk(2, -1)  # NormalParamExtractor's own steps, without its call
        scale = extractor.scale_mapping(raw)
        if self.clamp_scale:
            scale = scale.clamp_min(extractor.scale_lb)
        if flat:
            loc, scale = (t.reshape(*x.shape[:-1], t.shape[-1]) for t in (loc, scale))
        if self.tanh_normal:
            bounds = () if self.mid is None else (self.mid, self.half)
            action, log_prob = F.tanh_normal_rsample(loc, scale, *bounds)
        else:
            dist = prob.distribution_class(loc=loc, scale=scale, **prob.distribution_kwargs)
            action, log_prob = rsample_and_log_prob(dist)
        return action, log_prob, scale
