"""Fixed networks, batches and plain-tensor reference computations for the loss tests.

The reference functions read the loss's parameters but compute every formula by hand from
the raw MLPs (``torch.tanh``, ``torch.distributions.Normal``, explicit loops), so they share
no code path with the losses beyond the linear layers themselves.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from cc_torchrl.modules import make_deterministic_actor, make_qvalue, make_tanh_normal_actor

OBS_DIM = 3
ACT_DIM = 2
BATCH = 16
HIDDEN = (32, 32)
# unequal per-dimension bounds: any code that uses one dimension's range for all fails
LOW = torch.tensor([-1.0, -2.0])
HIGH = torch.tensor([1.0, 0.5])
SPEC = Bounded(LOW, HIGH, (ACT_DIM,))

DEFAULT_KEYS = {
    "observation": "observation",
    "action": "action",
    "state_action_value": "state_action_value",
    "reward": "reward",
    "done": "done",
    "terminated": "terminated",
    "priority": "td_error",
    "priority_weight": "priority_weight",
}
RENAMED_KEYS = {
    "observation": ("agent", "obs"),
    "action": "act",
    "state_action_value": "q",
    "reward": "rew",
    "done": "finished",
    "terminated": "term",
    "priority": "prio",
    "priority_weight": "is_weight",
}
LOSS_KEYS = [k for k in DEFAULT_KEYS if k != "observation"]


def deterministic_actor(keys=DEFAULT_KEYS, seed: int = 0):
    torch.manual_seed(seed)
    return make_deterministic_actor(
        OBS_DIM, SPEC, hidden_sizes=HIDDEN, observation_key=keys["observation"], action_key=keys["action"]
    )


def stochastic_actor(keys=DEFAULT_KEYS, seed: int = 0):
    torch.manual_seed(seed)
    return make_tanh_normal_actor(
        OBS_DIM, SPEC, hidden_sizes=HIDDEN, observation_key=keys["observation"], action_key=keys["action"]
    )


def critics(n: int, keys=DEFAULT_KEYS, seed: int = 1):
    torch.manual_seed(seed)
    return [
        make_qvalue(
            OBS_DIM,
            ACT_DIM,
            hidden_sizes=HIDDEN,
            observation_key=keys["observation"],
            action_key=keys["action"],
            value_key=keys["state_action_value"],
        )
        for _ in range(n)
    ]


def make_batch(
    batch: int = BATCH,
    *,
    seed: int = 0,
    keys=DEFAULT_KEYS,
    terminated: torch.Tensor | None = None,
    done: torch.Tensor | None = None,
) -> TensorDict:
    """A batch of transitions with actions inside the bounds; some terminal, some truncated."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(batch, OBS_DIM, generator=g)
    next_obs = torch.randn(batch, OBS_DIM, generator=g)
    action = LOW + (HIGH - LOW) * torch.rand(batch, ACT_DIM, generator=g)
    reward = torch.randn(batch, 1, generator=g)
    if terminated is None:
        terminated = torch.arange(batch).remainder(4).eq(0).unsqueeze(-1)
    if done is None:
        done = terminated | torch.arange(batch).remainder(4).eq(1).unsqueeze(-1)
    return TensorDict(
        {
            keys["observation"]: obs,
            keys["action"]: action,
            "next": {
                keys["observation"]: next_obs,
                keys["reward"]: reward,
                keys["done"]: done,
                keys["terminated"]: terminated,
            },
        },
        [batch],
    )


def columns(td: TensorDict, keys=DEFAULT_KEYS):
    """``(obs, action, reward, terminated, next_obs)`` as plain tensors, rewards flattened."""
    return (
        td[keys["observation"]],
        td[keys["action"]],
        td["next", keys["reward"]].squeeze(-1),
        td["next", keys["terminated"]].squeeze(-1).float(),
        td["next", keys["observation"]],
    )


def _member(params, member):
    params = params.detach()
    return params if member is None else params[member]


def clip(x: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """``min(max(x, low), high)`` by hand, per dimension."""
    return torch.maximum(torch.minimum(x, high), low)


def squash(pre: torch.Tensor) -> torch.Tensor:
    """``low + (high - low) (tanh(x) + 1) / 2`` by hand."""
    return LOW + (HIGH - LOW) * (torch.tanh(pre) + 1) / 2


def raw_actor(loss, obs: torch.Tensor, *, target: bool = False, member: int | None = None) -> torch.Tensor:
    """A deterministic actor's action from its raw MLP and a hand-written tanh squash."""
    params = loss.target_actor_network_params if target else loss.actor_network_params
    net = loss.actor_network
    with _member(params, member).to_module(net):
        pre = net.module[0].module(obs)
    return squash(pre)


def raw_critic(loss, obs: torch.Tensor, action: torch.Tensor, *, member: int, target: bool = False) -> torch.Tensor:
    """Critic ``member``'s value from its raw MLP (which concatenates its inputs)."""
    params = loss.target_critic_params if target else loss.critic_params
    with _member(params, member if loss.num_qvalue_nets > 1 else None).to_module(loss.critic):
        return loss.critic.module(obs, action).squeeze(-1)


def raw_tanh_normal(loss, obs: torch.Tensor, eps: torch.Tensor, *, target: bool = False):
    """Reparameterized tanh-normal sample and its log-probability, by hand."""
    params = loss.target_actor_network_params if target else loss.actor_network_params
    net = loss.actor_network
    with params.detach().to_module(net):
        loc, scale = net.module[0].module(obs)
    pre = loc + scale * eps
    half = (HIGH - LOW) / 2
    action = LOW + half * (torch.tanh(pre) + 1)
    log_prob = torch.distributions.Normal(loc, scale).log_prob(pre).sum(-1)
    log_prob = log_prob - torch.log(half * (1 - torch.tanh(pre) ** 2)).sum(-1)
    return action, log_prob


def gaussian_density(eps: torch.Tensor, sigma: float) -> torch.Tensor:
    """Product over action dimensions of the N(0, sigma^2) density, by hand."""
    dens = torch.exp(-0.5 * (eps / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
    return dens.prod(-1)


class WrappedMLP(torch.nn.Module):
    """The same MLP behind a module of another type: the losses' generic (vmap) critic path."""

    def __init__(self, mlp):
        super().__init__()
        self.mlp = mlp

    def forward(self, *inputs):
        return self.mlp(*inputs)


def generic_critics(n: int, keys=DEFAULT_KEYS, seed: int = 1):
    """:func:`critics` with every MLP wrapped, so that no fast path recognises them."""
    from torchrl.modules import ValueOperator

    return [ValueOperator(WrappedMLP(c.module), in_keys=c.in_keys, out_keys=c.out_keys) for c in critics(n, keys, seed)]


def generic_deterministic_actor(keys=DEFAULT_KEYS, seed: int = 0):
    """:func:`deterministic_actor` with its MLP wrapped: the losses' generic (module) actor path."""
    actor = deterministic_actor(keys, seed)
    body = actor.module[0]
    body.module = WrappedMLP(body.module)
    return actor


def generic_stochastic_actor(keys=DEFAULT_KEYS, seed: int = 0):
    """:func:`stochastic_actor` with its MLP wrapped: the losses' generic (module) actor path."""
    actor = stochastic_actor(keys, seed)
    net = actor.module[0].module
    net[0] = WrappedMLP(net[0])
    return actor
