"""Builders for the actors and critics the losses train.

All of them are assembled from TorchRL's own modules (:class:`~torchrl.modules.MLP`,
:class:`~torchrl.modules.TanhModule`, :class:`~torchrl.modules.ProbabilisticActor`,
:class:`~torchrl.modules.TanhNormal`, :class:`~torchrl.modules.ValueOperator`) and read and
write the keys ``"observation"``, ``"action"`` and ``"state_action_value"``.
"""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data.tensor_specs import TensorSpec
from torchrl.modules import MLP, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator

from cc_torchrl.modules.acting import GaussianExploration, OrnsteinUhlenbeckExploration, TanhNormalSampler
from cc_torchrl.objectives.common import action_bounds

__all__ = [
    "ACTIVATIONS",
    "make_deterministic_actor",
    "make_tanh_normal_actor",
    "make_qvalue",
    "GaussianExploration",
    "TanhNormalSampler",
    "OrnsteinUhlenbeckExploration",
]

#: Activation names accepted by the builders (and by ``network.activation``).
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
}


def _activation(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation={name!r} is not supported; expected one of {sorted(ACTIVATIONS)}.")
    return ACTIVATIONS[name]


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str) -> MLP:
    hidden = list(hidden_sizes)
    if not hidden or any(int(h) < 1 for h in hidden):
        raise ValueError(f"hidden_sizes={hidden!r} is not supported; expected one or more sizes >= 1.")
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=[int(h) for h in hidden],
        activation_class=_activation(activation),
    )


def make_deterministic_actor(
    obs_dim: int,
    action_spec: TensorSpec,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDictSequential:
    """A deterministic actor ``observation -> action``, squashed into the spec's bounds by tanh.

    The bounds are per action dimension: ``low + (high - low) (tanh(x) + 1) / 2``.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 2.0]), (2,))
        >>> actor = make_deterministic_actor(3, spec, hidden_sizes=(8,))
        >>> from tensordict import TensorDict
        >>> actor(TensorDict({"observation": torch.randn(5, 3)}, [5]))["action"].shape
        torch.Size([5, 2])
    """
    low, high = action_bounds(action_spec, action_key, "make_deterministic_actor")
    net = _mlp(obs_dim, low.numel(), hidden_sizes, activation)
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[observation_key], out_keys=["action_preactivation"]),
        TanhModule(in_keys=["action_preactivation"], out_keys=[action_key], low=low, high=high),
    )


def make_tanh_normal_actor(
    obs_dim: int,
    action_spec: TensorSpec,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> ProbabilisticActor:
    """A tanh-squashed Gaussian actor (SAC), writing ``loc``, ``scale`` and ``action``.

    Its deterministic mode (:attr:`~torchrl.envs.ExplorationType.DETERMINISTIC`) acts with the
    tanh of the mean.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> actor = make_tanh_normal_actor(3, spec, hidden_sizes=(8,))
        >>> from tensordict import TensorDict
        >>> actor(TensorDict({"observation": torch.randn(5, 3)}, [5]))["action"].shape
        torch.Size([5, 2])
    """
    low, high = action_bounds(action_spec, action_key, "make_tanh_normal_actor")
    net = nn.Sequential(_mlp(obs_dim, 2 * low.numel(), hidden_sizes, activation), NormalParamExtractor())
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
    )


def make_qvalue(
    obs_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    value_key: NestedKey = "state_action_value",
) -> ValueOperator:
    """A critic ``(observation, action) -> state_action_value``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> critic = make_qvalue(3, 2, hidden_sizes=(8,))
        >>> td = TensorDict({"observation": torch.randn(5, 3), "action": torch.randn(5, 2)}, [5])
        >>> critic(td)["state_action_value"].shape
        torch.Size([5, 1])
    """
    net = _mlp(obs_dim + action_dim, 1, hidden_sizes, activation)
    return ValueOperator(net, in_keys=[observation_key, action_key], out_keys=[value_key])
