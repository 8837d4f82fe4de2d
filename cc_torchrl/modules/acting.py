"""Lean acting modules: exploration written as a few tensor operations per step.

The collector calls its policy once per frame, with a batch of one environment, so the
per-call overhead of the modules matters as much as their arithmetic. TorchRL's
:class:`~torchrl.modules.AdditiveGaussianModule` checks the action against its spec
(``spec.is_in``) and projects it (``spec.project``) on every call, and a
:class:`~torchrl.modules.ProbabilisticActor` builds a :class:`~torchrl.modules.TanhNormal`
(a distribution and its transforms) on every call. The modules here do the same things as
tensor expressions over bounds held as buffers:

* :class:`GaussianExploration` adds Gaussian noise to an action and clamps it to the bounds;
* :class:`TanhNormalSampler` draws SAC's tanh-squashed Gaussian action from the actor's
  ``loc`` and ``scale`` (or acts with the tanh of ``loc``);
* :class:`OrnsteinUhlenbeckExploration` advances DDPG's Ornstein-Uhlenbeck noise one step,
  its state in the tensordict under TorchRL's keys, and adds it to the action, replacing
  :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule`.

Each draws its noise with the same call, in the same order, as the TorchRL module it
replaces, so the same seed gives the same actions, bit for bit (``tests/modules``).
"""

from __future__ import annotations

import math
import warnings

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, expand_right
from torch import Tensor
from torchrl.envs.utils import ExplorationType, exploration_type

from cc_torchrl.objectives.common import check_per_dimension, checked_bounds
from cc_torchrl.objectives.engine import tanh_normal_bounds
from cc_torchrl.objectives.functional import _tanh_normal_draw

__all__ = ["GaussianExploration", "TanhNormalSampler", "OrnsteinUhlenbeckExploration"]


def _key_tuple(key: NestedKey) -> tuple:
    """A nested key as a tuple (``"a"`` and ``("a",)`` are one key)."""
    return key if isinstance(key, tuple) else (key,)


def _powers_of_two(tensor: Tensor) -> bool:
    """Whether every value is a power of two (multiplying by it is exact, barring overflow)."""
    mantissa, _ = torch.frexp(tensor)
    return bool((mantissa.abs() == 0.5).all())


class GaussianExploration(TensorDictModuleBase):
    """Gaussian exploration noise: ``clamp(action + sigma * scale * N(0, I), low, high)``.

    It acts where ``torchrl.envs.utils.exploration_type()`` is ``RANDOM`` or ``None`` (a
    collector's mode; the condition of TorchRL's
    :class:`~torchrl.modules.AdditiveGaussianModule`); under ``DETERMINISTIC``, ``MODE`` and
    ``MEAN`` the action is left as it is. The noise is drawn by ``torch.randn_like(action)``
    and scaled by ``scale`` then ``sigma``, the draw and the order of
    :class:`~torchrl.modules.AdditiveGaussianModule` with ``std=scale`` and
    ``sigma_init=sigma_end=sigma``: the same seed gives the same float32 actions, bit for bit (where
    ``scale`` or ``sigma`` holds only powers of two, 1 included, the two factors are folded
    into one multiplication, which is then exact). Unlike that module it neither checks the
    action against a spec nor anneals ``sigma``. The bounds, ``sigma`` and ``scale`` are
    buffers: ``.to(device)`` moves them.

    What it buys, as ``python -m benchmarks.acting_step --rounds 3 --calls 1000 --collector``
    measured it (``benchmarks/results/acting_step.md``: one HalfCheetah-v5 environment,
    ``RANDOM``, no grad, 2 threads; the median of per-round ratios): TD3's policy costs 104.5 us a
    call with it against 171.9 us with ``AdditiveGaussianModule`` (1.65x; the noise alone 34.5
    against 101.9 us; 256-256 networks; 1.68x at 400-300), SD3's 142.7 against 219.9 us (1.54x;
    1.55x at 400-300), and a TorchRL ``Collector`` runs 1.17x (TD3: 1482 against 1272 frames/s)
    and 1.14x (SD3: 1250 against 1098) as many frames per second.

    Args:
        low: the lower action bound per dimension (a tensor of the action's trailing shape).
        high: the upper bound, of ``low``'s shape, above it in every dimension; either bound
            may be infinite.
        sigma: the noise's standard deviation in units of ``scale``, ``>= 0``: a number or a
            tensor broadcastable to the bounds.
        scale: the unit of ``sigma`` per dimension (``> 0``; for instance half the action
            range); ``None``: 1.

    Keyword Args:
        action_key: the key the action is read from and written to.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> noise = GaussianExploration(-torch.ones(2), torch.ones(2), sigma=0.1)
        >>> td = TensorDict({"action": torch.tensor([0.0, 0.99])}, [])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     noisy = noise(td.clone())["action"]
        >>> bool((noisy.abs() <= 1).all()) and not torch.equal(noisy, td["action"])
        True
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     noise(td.clone())["action"]
        tensor([0.0000, 0.9900])
    """

    def __init__(self, low, high, sigma, scale=None, *, action_key: NestedKey = "action") -> None:
        owner = type(self).__name__
        low, high = checked_bounds(low, high, owner)
        sigma = check_per_dimension("sigma", sigma, low, owner, positive=False)
        scale = check_per_dimension("scale", 1.0 if scale is None else scale, low, owner, positive=True)
        super().__init__()
        self.action_key = action_key
        self.in_keys = [action_key]
        self.out_keys = [action_key]
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("sigma", sigma)
        self.register_buffer("scale", scale)
        #: ``scale * sigma`` per dimension: the noise's standard deviation in action units
        self.register_buffer("std", torch.broadcast_to(scale * sigma, low.shape).clone())
        # one multiplication where it equals the two (a factor that is a power of two is exact)
        self._folded = _powers_of_two(scale) or _powers_of_two(sigma)

    def extra_repr(self) -> str:
        return f"action_key={self.action_key!r}, std={self.std.tolist()}"

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the noisy action into ``tensordict`` (under ``RANDOM`` or no exploration type)."""
        mode = exploration_type()
        if mode is ExplorationType.RANDOM or mode is None:
            action = tensordict.get(self.action_key)
            noise = torch.randn_like(action)
            if self._folded:
                noise.mul_(self.std)
            else:
                noise.mul_(self.scale).mul_(self.sigma)
            tensordict.set(self.action_key, torch.clamp(noise.add_(action), self.low, self.high))
        return tensordict


class TanhNormalSampler(TensorDictModuleBase):
    r"""SAC's acting step: the tanh-squashed Gaussian action, without a distribution object.

    ``head`` (the module of a tanh-normal :class:`~torchrl.modules.ProbabilisticActor` that
    writes ``loc`` and ``scale``) runs first; then, with :math:`m = (\text{high} +
    \text{low}) / 2` and :math:`h = (\text{high} - \text{low}) / 2`,

    * where ``torchrl.envs.utils.exploration_type()`` is ``RANDOM``:
      :math:`a = m + h \tanh(\text{loc} + \text{scale}\,\epsilon)`,
      :math:`\epsilon \sim \mathcal N(0, I)`;
    * otherwise: :math:`a = m + h \tanh(\text{loc})`, the ``deterministic_sample`` of
      TorchRL's :class:`~torchrl.modules.TanhNormal`;
    * with no exploration type set, ``default_interaction_type`` decides, as it does for the
      actor (``DETERMINISTIC`` by default).

    The tanh is clamped to :math:`\pm(1 - r)`, with :math:`r` the resolution of the dtype
    (``1e-6`` for float32), as TanhNormal's safe tanh clamps it, and :math:`m + h\,\cdot` is
    skipped for bounds of :math:`\pm 1`, as TanhNormal skips it. The noise is one
    ``torch.randn_like(loc)``, the draw of TanhNormal's ``rsample``, and the arithmetic is
    TorchRL's, in its order: the same seed gives the ProbabilisticActor's actions, bit for bit.
    The draw is the one :func:`~cc_torchrl.objectives.functional.tanh_normal_rsample` makes for
    the SAC loss (one private function computes both), with the clamp. Where TanhNormal has no
    closed form (``MODE`` raises, ``MEAN`` averages a thousand draws) this module acts
    deterministically. It writes ``loc``, ``scale`` and the action, no log-probability.

    It runs ``head`` itself, not a copy: it acts with the parameters being trained, and a
    collector that syncs the weights of its policy syncs ``head``'s.

    What it buys, as ``python -m benchmarks.acting_step --rounds 3 --calls 1000 --collector``
    measured it (``benchmarks/results/acting_step.md``: one HalfCheetah-v5 environment,
    ``RANDOM``, no grad, 2 threads; the median of per-round ratios): SAC's policy costs 78.5 us a
    call with it against 237.3 us with the ``ProbabilisticActor``'s TanhNormal (3.01x; the
    sampling alone 19.9 against 178.6 us; 256-256 networks; 3.03x at 400-300), and a TorchRL
    ``Collector`` runs 1.67x as many frames per second (1546 against 926).

    Args:
        head: the module writing ``loc`` and ``scale`` (``actor.module[0]`` of the actor that
            :func:`~cc_torchrl.modules.make_tanh_normal_actor` builds).
        low: the lower action bound per dimension.
        high: the upper bound, of ``low``'s shape, finite and above it in every dimension.

    Keyword Args:
        loc_key: where ``head`` writes the location.
        scale_key: where ``head`` writes the scale.
        action_key: where the action is written.
        default_interaction_type: the mode used when no exploration type is set.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from cc_torchrl.modules import make_tanh_normal_actor
        >>> actor = make_tanh_normal_actor(3, Bounded(-torch.ones(2), torch.ones(2), (2,)), hidden_sizes=(8,))
        >>> sampler = TanhNormalSampler.from_actor(actor)
        >>> td = TensorDict({"observation": torch.randn(5, 3)}, [5])
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     torch.equal(sampler(td.clone())["action"], actor(td.clone())["action"])
        True
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     _ = torch.manual_seed(0); ours = sampler(td.clone())["action"]
        ...     _ = torch.manual_seed(0); theirs = actor(td.clone())["action"]
        >>> torch.equal(ours, theirs)
        True
    """

    def __init__(
        self,
        head: TensorDictModuleBase,
        low,
        high,
        *,
        loc_key: NestedKey = "loc",
        scale_key: NestedKey = "scale",
        action_key: NestedKey = "action",
        default_interaction_type: ExplorationType = ExplorationType.DETERMINISTIC,
    ) -> None:
        owner = type(self).__name__
        if not isinstance(head, TensorDictModuleBase):
            raise ValueError(f"{owner}: head={type(head).__name__} is not supported; expected a tensordict "
                             "module (a TensorDictModuleBase) writing the location and the scale.")
        missing = [key for key in (loc_key, scale_key) if key not in list(head.out_keys)]
        if missing:
            raise ValueError(f"{owner}: head writes {list(head.out_keys)}, not {missing}; expected its out_keys to "
                             f"hold loc_key={loc_key!r} and scale_key={scale_key!r}.")
        low, high = checked_bounds(low, high, owner)
        if not bool((low.isfinite() & high.isfinite()).all()):
            raise ValueError(f"{owner}: low={low.tolist()!r}, high={high.tolist()!r} are not all finite; "
                             "expected finite bounds (the tanh maps onto [low, high]).")
        try:
            default_interaction_type = ExplorationType(default_interaction_type)
        except ValueError:
            raise ValueError(f"{owner}: default_interaction_type={default_interaction_type!r} is not supported; "
                             f"expected one of {[m.name for m in ExplorationType]}.") from None
        super().__init__()
        self.head = head
        self.loc_key, self.scale_key, self.action_key = loc_key, scale_key, action_key
        self.default_interaction_type = default_interaction_type
        self.in_keys = list(head.in_keys)
        self.out_keys = [*head.out_keys, action_key]
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("mid", (high + low) / 2)
        self.register_buffer("half_width", (high - low) / 2)
        # TanhNormal adds its affine map only for bounds other than +-1
        self._affine = not (bool((low == -1).all()) and bool((high == 1).all()))
        self._limits: dict[torch.dtype, float] = {}

    @classmethod
    def from_actor(cls, actor: TensorDictModuleBase) -> TanhNormalSampler:
        """The sampler of a tanh-normal :class:`~torchrl.modules.ProbabilisticActor`.

        ``actor`` is a probabilistic sequence of two modules -- a head writing the
        distribution's ``loc`` and ``scale``, then a module drawing from a
        :class:`~torchrl.modules.TanhNormal` with default options -- as
        :func:`~cc_torchrl.modules.make_tanh_normal_actor` builds it. The distributions taken
        are those the SAC loss's raw-tensor draw takes (one parser,
        ``cc_torchrl.objectives.engine.tanh_normal_bounds``): ``distribution_class`` TanhNormal
        itself, and ``distribution_kwargs`` holding only ``low`` and ``high``, ``tanh_loc=False``,
        ``safe_tanh=True``, ``event_dims`` ``None`` or ``1``, and ``upscale`` (unread without
        ``tanh_loc``). Here the bounds must be tensors, one per action dimension (at least one
        of the two; the other may be a number). The bounds, keys and
        ``default_interaction_type`` are the actor's; its head is shared, not copied.
        """
        owner = f"{cls.__name__}.from_actor"
        modules = list(getattr(actor, "module", None) or [])
        prob = modules[-1] if len(modules) == 2 else None
        if prob is None or not hasattr(prob, "distribution_class"):
            raise ValueError(f"{owner}: actor={type(actor).__name__} is not supported; expected a probabilistic "
                             "actor of two modules (a head writing loc and scale, then the distribution's).")
        low, high = tanh_normal_bounds(prob, owner)
        if getattr(prob, "num_samples", None) is not None:
            raise ValueError(f"{owner}: the actor draws num_samples={prob.num_samples}; expected one draw per call.")
        params = dict(zip(prob.dist_keys, prob.in_keys, strict=True))
        if set(params) != {"loc", "scale"} or len(prob.out_keys) != 1:
            raise ValueError(f"{owner}: the actor reads {params} and writes {list(prob.out_keys)}; expected "
                             "loc and scale in, one action out.")
        if not isinstance(low, Tensor) and not isinstance(high, Tensor):
            raise ValueError(f"{owner}: the actor's bounds low={low!r}, high={high!r} are numbers; expected one "
                             "bound per action dimension (tensors), as make_tanh_normal_actor passes them.")
        if not isinstance(low, Tensor):
            low = torch.full_like(high, float(low))
        if not isinstance(high, Tensor):
            high = torch.full_like(low, float(high))
        return cls(modules[0], low, high, loc_key=params["loc"], scale_key=params["scale"],
                   action_key=prob.out_keys[0], default_interaction_type=prob.default_interaction_type)

    def extra_repr(self) -> str:
        return (f"action_key={self.action_key!r}, low={self.low.tolist()}, high={self.high.tolist()}, "
                f"default_interaction_type={self.default_interaction_type.name}")

    def _limit(self, dtype: torch.dtype) -> float:
        limit = self._limits.get(dtype)
        if limit is None:
            limit = self._limits[dtype] = 1.0 - torch.finfo(dtype).resolution
        return limit

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``loc``, ``scale`` and the action into ``tensordict``."""
        tensordict = self.head(tensordict)
        loc = tensordict.get(self.loc_key)
        mode = exploration_type()
        if mode is None:
            mode = self.default_interaction_type
        scale = tensordict.get(self.scale_key) if mode is ExplorationType.RANDOM else None
        mid, half = (self.mid, self.half_width) if self._affine else (None, None)
        action, _, _ = _tanh_normal_draw(loc, scale, mid, half, self._limit(loc.dtype), keep_noise=False)
        tensordict.set(self.action_key, action)
        return tensordict


class OrnsteinUhlenbeckExploration(TensorDictModuleBase):
    r"""Ornstein-Uhlenbeck exploration noise (DDPG's), its state carried in the tensordict.

    Each call advances the process one step and adds it to the action:

    .. math::

        n_t = n_{t-1} + \theta\,(\mu - n_{t-1})\,dt + \sigma \sqrt{dt}\;\epsilon_t,
        \qquad \epsilon_t \sim \mathcal N(0, I), \qquad
        a_t = \operatorname{clamp}(a_t^{\text{actor}} + n_t, \text{low}, \text{high}).

    This is TorchRL's :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule` as the
    pipeline configured it (``eps_init=eps_end=1``, no annealing of ``sigma``, ``x0=0``),
    in a few tensor operations:

    * the state is two entries of the tensordict, TorchRL's keys: the previous noise
      (``"_ou_prev_noise"``, the action's shape) and the step count (``"_ou_steps"``, the
      batch's shape, ``int64``). Where the step count is missing (the first call) both start
      at zero; the collector carries both from one step to the next (it finds them with the
      trial call it makes to a policy without a spec, and leaves them out of the batches it
      yields, as private keys);
    * where ``is_init_key`` (an :class:`~torchrl.envs.InitTracker`'s flag, per copy of a
      batched environment) is True, the noise and the step count restart at zero before the
      step, for that copy alone; a flag of shape ``[*batch, 1]`` is squeezed, one with fewer
      dimensions than the batch is expanded on the right, one with more is reduced by "any",
      as TorchRL does. Without the flag nothing is ever reset (a warning is issued once);
    * it acts where ``torchrl.envs.utils.exploration_type()`` is ``RANDOM`` or ``None`` (a
      collector's mode), TorchRL's condition; in any other mode the action, the state and the
      generator are left alone;
    * the noisy action is clamped to the bounds, which is what TorchRL's projection onto the
      spec does (it clamps where the action is outside). Unlike TorchRL's module, it neither
      checks the action against the spec first nor projects the actor's action in the other
      modes (an actor squashed by a tanh is inside its bounds).

    The noise is one ``torch.randn_like`` per call, and the arithmetic is TorchRL's, in its
    order: ``prev + (theta * (mu - prev)) * dt``, plus ``(sigma * sqrt(dt)) * eps`` with
    ``sqrt(dt)`` taken in double precision; ``theta``, ``sigma``, ``mu`` and ``dt`` are held in
    the bounds' dtype, the float32 to which TorchRL's Python numbers are rounded when they
    multiply float32 tensors. The same seed gives TorchRL's float32 actions and state, bit for
    bit, alone and inside a collector, batched or not (``tests/modules``). What differs: TorchRL
    starts the state in the default dtype, this module in the action's (the same for float32
    actions); the step count is kept for TorchRL's sake (its ``sigma`` annealing, which the
    pipeline leaves off, reads it) and there is no ``step()`` (the annealing of ``eps``). The
    bounds and the process's parameters are buffers: ``.to(device)`` moves them.

    What it buys, as ``python -m benchmarks.acting_step --rounds 3 --calls 1000 --collector``
    measured it (``benchmarks/results/acting_step.md``: one HalfCheetah-v5 environment,
    ``RANDOM``, no grad, 2 threads; the median of per-round ratios): DDPG's policy costs 130.1 us
    a call with it against 255.6 us with ``OrnsteinUhlenbeckProcessModule`` (1.97x; the noise
    alone 62.2 against 187.6 us; 256-256 networks; 1.98x at 400-300), and a TorchRL
    ``Collector`` runs 1.42x as many frames per second (1342 against 934).

    Args:
        low: the lower action bound per dimension (a tensor of the action's trailing shape).
        high: the upper bound, of ``low``'s shape, above it in every dimension; either bound
            may be infinite.
        theta: the rate of mean reversion, ``>= 0``: a number or a tensor broadcastable to
            the bounds.
        sigma: the noise scale in action units, ``>= 0``: a number or a tensor broadcastable to
            the bounds.
        mu: the mean the process reverts to, finite.
        dt: the time step, a number ``> 0`` (TorchRL's default, ``0.01``).

    Keyword Args:
        action_key: the key the action is read from and written to.
        is_init_key: the key of the episode-start flag.
        noise_key: where the previous noise is kept.
        steps_key: where the step count is kept.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> ou = OrnsteinUhlenbeckExploration(-torch.ones(2), torch.ones(2), theta=0.15, sigma=0.2)
        >>> td = TensorDict({"action": torch.zeros(3, 2), "is_init": torch.ones(3, 1, dtype=torch.bool)}, [3])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     td = ou(td)
        ...     td["action"] = torch.zeros(3, 2)  # the actor's next action
        ...     td["is_init"] = torch.tensor([[False], [True], [False]])  # copy 1 starts an episode
        ...     td = ou(td)
        >>> td["_ou_steps"]
        tensor([2, 1, 2])
        >>> bool((td["action"] == td["_ou_prev_noise"]).all())  # the actor's action was 0
        True
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     ou(TensorDict({"action": torch.zeros(2)}, []))["action"]
        tensor([0., 0.])
    """

    def __init__(
        self,
        low,
        high,
        theta=0.15,
        sigma=0.2,
        mu=0.0,
        dt: float = 1e-2,
        *,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        noise_key: NestedKey = "_ou_prev_noise",
        steps_key: NestedKey = "_ou_steps",
    ) -> None:
        owner = type(self).__name__
        low, high = checked_bounds(low, high, owner)
        theta = check_per_dimension("theta", theta, low, owner, positive=False)
        sigma = check_per_dimension("sigma", sigma, low, owner, positive=False)
        mu = check_per_dimension("mu", mu, low, owner, positive=None)
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"{owner}: dt={dt!r} is not supported; expected a finite number > 0.")
        keys = {"action_key": action_key, "noise_key": noise_key, "steps_key": steps_key}
        if len({_key_tuple(k) for k in keys.values()}) != len(keys):
            raise ValueError(f"{owner}: {', '.join(f'{k}={v!r}' for k, v in keys.items())} are not supported; "
                             "expected three different keys.")
        super().__init__()
        self.action_key, self.is_init_key = action_key, is_init_key
        self.noise_key, self.steps_key = noise_key, steps_key
        self.in_keys = [action_key]
        self.out_keys = [action_key, noise_key, steps_key]
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("theta", theta)
        self.register_buffer("sigma", sigma)
        self.register_buffer("mu", mu)
        self.register_buffer("dt", torch.tensor(float(dt), dtype=low.dtype))
        #: ``sigma * sqrt(dt)``: the standard deviation of one step's increment, in action units
        self.register_buffer("diffusion", sigma * math.sqrt(float(dt)))
        self._warned = False

    def extra_repr(self) -> str:
        return (f"action_key={self.action_key!r}, theta={self.theta.tolist()}, sigma={self.sigma.tolist()}, "
                f"mu={self.mu.tolist()}, dt={self.dt.item():g}")

    def _batch_shape(self, tensordict: TensorDictBase) -> torch.Size:
        """The batch shape of the tensordict the action lives in (TorchRL's step-count shape)."""
        key = self.action_key
        if isinstance(key, tuple) and len(key) > 1:
            return tensordict.get(key[:-1]).batch_size
        return tensordict.batch_size

    def _reset_mask(self, is_init: Tensor, batch: torch.Size) -> Tensor:
        """``is_init`` brought to the batch shape, as TorchRL's process brings it."""
        if is_init.dim() > 1 and is_init.shape[-1] == 1:
            is_init = is_init.squeeze(-1)
        if len(batch) >= is_init.dim():
            try:
                is_init = expand_right(is_init, batch)
            except RuntimeError:
                pass  # the shapes do not fit: reported below
        else:
            is_init = is_init.sum(tuple(range(len(batch), is_init.dim())), dtype=torch.bool)
        if is_init.shape != batch:
            raise ValueError(f"{type(self).__name__}: {self.is_init_key!r} has shape {tuple(is_init.shape)} where "
                             f"the action's batch is {tuple(batch)}; expected a flag per batch element.")
        return is_init

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Advance the process one step and write the noisy action and the state (under ``RANDOM``)."""
        mode = exploration_type()
        if mode is not ExplorationType.RANDOM and mode is not None:
            return tensordict
        action = tensordict.get(self.action_key)
        steps = tensordict.get(self.steps_key, None)
        if steps is None:
            prev = torch.zeros_like(action)
            steps = torch.zeros(self._batch_shape(tensordict), dtype=torch.long, device=action.device)
        else:
            prev = tensordict.get(self.noise_key)
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is not None:
            mask = self._reset_mask(is_init, self._batch_shape(tensordict))
            steps = steps.masked_fill(mask, 0)
            prev = prev.masked_fill(mask.reshape(mask.shape + (1,) * (prev.dim() - mask.dim())), 0)
        elif not self._warned:
            self._warned = True
            warnings.warn(f"{type(self).__name__}: the tensordict has no {self.is_init_key!r} entry, so the noise "
                          "is never reset at episode starts; add torchrl.envs.InitTracker to the environment.",
                          stacklevel=2)
        # TorchRL's order: prev + (theta * (mu - prev)) * dt + (sigma * sqrt(dt)) * eps
        noise = torch.sub(self.mu, prev).mul_(self.theta).mul_(self.dt).add_(prev)
        noise.add_(torch.randn_like(prev).mul_(self.diffusion))
        tensordict.set(self.noise_key, noise)
        tensordict.set(self.action_key, torch.clamp(action + noise, self.low, self.high))
        tensordict.set(self.steps_key, steps + 1)
        return tensordict
