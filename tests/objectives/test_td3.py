import math

import pytest
import torch
from torchrl.objectives import TD3Loss as TorchRLTD3Loss

from cc_torchrl.objectives import TD3Loss
from cc_torchrl.objectives.functional import smoothed_target_action
from tests.objectives.contract import LossContract, seeded
from tests.objectives.helpers import (
    DEFAULT_KEYS,
    HIGH,
    LOW,
    SPEC,
    clip,
    columns,
    critics,
    deterministic_actor,
    generic_critics,
    generic_deterministic_actor,
    make_batch,
    raw_actor,
    raw_critic,
)


class TestTD3Loss(LossContract):
    extra_diagnostics = ("q_gap", "state_action_value_actor")

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("policy_noise", 0.4)  # large enough that the clip at 0.5 bites
        return TD3Loss(deterministic_actor(keys), critics(2, keys), action_spec=SPEC, **kwargs)

    def reference(self, loss, td, seed):
        obs, action, reward, term, next_obs = columns(td)
        gamma = float(loss.value_estimator.gamma)
        sigma, c = float(loss.policy_noise), float(loss.noise_clip)
        torch.manual_seed(seed)
        eps = torch.randn(next_obs.shape[0], action.shape[-1])
        noise = clip(sigma * eps, torch.tensor(-c), torch.tensor(c))
        next_action = clip(raw_actor(loss, next_obs, target=True) + noise, LOW, HIGH)
        next_q = [raw_critic(loss, next_obs, next_action, member=i, target=True) for i in range(2)]
        next_value = torch.minimum(next_q[0], next_q[1])
        target = reward + gamma * (1 - term) * next_value
        loss_q = sum(((raw_critic(loss, obs, action, member=i) - target) ** 2).mean() for i in range(2))
        return {
            "target_value": target,
            "next_state_value": next_value,
            "loss_qvalue": loss_q,
            "loss_actor": -raw_critic(loss, obs, raw_actor(loss, obs), member=0).mean(),
        }


def test_defaults_follow_the_paper():
    loss = TD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC)
    assert loss.loss_function == "l2" and loss.num_qvalue_nets == 2
    assert float(loss.policy_noise) == pytest.approx(0.2) and float(loss.noise_clip) == pytest.approx(0.5)


def test_single_critic_is_expanded_to_independent_members():
    loss = TD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC)
    weight = loss.qvalue_network_params["module", "0", "weight"]
    assert weight.shape[0] == 2 and not torch.equal(weight[0], weight[1])


def test_per_dimension_noise_scale():
    loss = TD3Loss(
        deterministic_actor(), critics(2), action_spec=SPEC, policy_noise=torch.tensor([0.0, 0.3]), noise_clip=0.5
    )
    out = seeded(loss, make_batch())
    assert torch.isfinite(out["loss_qvalue"])
    loss.policy_noise = 0.1  # a schedulable buffer: assignment keeps device and dtype
    assert loss.policy_noise.dtype == torch.float32 and float(loss.policy_noise.max()) == pytest.approx(0.1)


@pytest.mark.parametrize("bad", [{"policy_noise": -0.1}, {"noise_clip": float("nan")}])
def test_bad_noise_is_named(bad):
    (name, value), = bad.items()
    with pytest.raises(ValueError, match=name):
        TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, **bad)


def test_action_spec_is_required_and_bounded():
    from torchrl.data import Unbounded

    with pytest.raises(ValueError, match="Bounded"):
        TD3Loss(deterministic_actor(), critics(2), action_spec=Unbounded((2,)))


def test_a_bounds_pair_is_made_floating_point_and_a_bad_bound_is_named():
    loss = TD3Loss(deterministic_actor(), critics(2), bounds=(torch.tensor([-1, -2]), torch.tensor([1, 2])))
    assert loss.action_low.dtype == loss.action_high.dtype == torch.get_default_dtype()
    assert loss.action_low.tolist() == [-1.0, -2.0] and loss.action_high.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match=r"TD3Loss: bounds' low='a' is not supported; expected a number or a tensor"):
        TD3Loss(deterministic_actor(), critics(2), bounds=("a", 1.0))
    with pytest.raises(ValueError, match=r"TD3Loss: bounds=\(1.0, -1.0\) has a low bound above its high bound"):
        TD3Loss(deterministic_actor(), critics(2), bounds=(1.0, -1.0))


@pytest.mark.parametrize("policy_noise", [0.0, 0.4])
def test_matches_torchrl_td3(policy_noise):
    actor, qs = deterministic_actor(), critics(2)
    kwargs = dict(action_spec=SPEC, policy_noise=policy_noise, noise_clip=0.5, loss_function="l2")
    ours, theirs = TD3Loss(actor, qs, **kwargs), TorchRLTD3Loss(actor, qs, num_qvalue_nets=2, **kwargs)
    td = make_batch()
    # TorchRL draws its smoothing noise with the same call at the same point: one seed gives
    # the same noise to both
    out, ref = seeded(ours, td.clone()), seeded(theirs, td.clone())
    for key in ("loss_actor", "loss_qvalue", "target_value", "next_state_value"):
        torch.testing.assert_close(out[key], ref[key], atol=1e-6, rtol=1e-6)


class TestTargetSmoothingDistribution:
    N = 200_000
    SIGMA, CLIP = 0.2, 0.5
    MU = torch.tensor([0.9, -1.9])  # near the high bound of dim 0 and the low bound of dim 1

    def sample(self, low=LOW, high=HIGH):
        g = torch.Generator().manual_seed(0)
        noise = self.SIGMA * torch.randn(self.N, 2, generator=g)
        return noise, smoothed_target_action(self.MU.expand(self.N, 2), noise, self.CLIP, low, high)

    def test_inside_the_per_dimension_bounds(self):
        _, action = self.sample()
        assert (action >= LOW).all() and (action <= HIGH).all()
        # both bounds are reached: dim 0 is clipped at 1.0, dim 1 at -2.0
        assert (action[:, 0] == 1.0).any() and (action[:, 1] == -2.0).any()

    def test_noise_is_clipped_to_c(self):
        inf = torch.full((2,), math.inf)
        noise, action = self.sample(-inf, inf)
        offset = action - self.MU
        assert offset.abs().max() <= self.CLIP + 1e-6
        clipped_share = (offset.abs() >= self.CLIP - 1e-6).float().mean()
        expected = math.erfc(self.CLIP / self.SIGMA / math.sqrt(2))  # P(|eps| > c) = 0.0124
        assert abs(clipped_share - expected) < 0.002
        inside = noise.abs() < self.CLIP
        torch.testing.assert_close(offset[inside], noise[inside])

    def test_mean_and_spread(self):
        inf = torch.full((2,), math.inf)
        _, action = self.sample(-inf, inf)
        offset = action - self.MU
        assert offset.mean(0).abs().max() < 0.003
        # the clip removes the tails, so the spread sits just below sigma
        assert (offset.std(0) < self.SIGMA).all() and (offset.std(0) > 0.95 * self.SIGMA).all()


class _SharedTrunkCritic(torch.nn.Module):
    def __init__(self, trunk):
        super().__init__()
        self.trunk = trunk
        self.head = torch.nn.Linear(16 + 2, 1)

    def forward(self, obs, action):
        return self.head(torch.cat([self.trunk(obs), action], -1))


@pytest.mark.parametrize("separate", [True, False])
def test_separate_losses_keeps_shared_parameters_out_of_the_critic_loss(separate):
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import TanhModule, ValueOperator

    torch.manual_seed(0)
    trunk = torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.ReLU())
    actor = TensorDictSequential(
        TensorDictModule(torch.nn.Sequential(trunk, torch.nn.Linear(16, 2)), ["observation"], ["pre"]),
        TanhModule(["pre"], ["action"], low=LOW, high=HIGH),
    )
    critic = ValueOperator(_SharedTrunkCritic(trunk), in_keys=["observation", "action"])
    loss = TD3Loss(actor, critic, action_spec=SPEC, separate_losses=separate)
    value, _ = seeded(loss.value_loss, make_batch())
    value.backward()
    trainable = dict(loss.named_parameters())
    critic_trunk = [n for n in trainable if n.startswith("qvalue_network_params.module.trunk")]
    assert bool(critic_trunk) is not separate, "shared weights are trainable by the critic only without separation"
    assert all(trainable[n].grad is not None for n in trainable if ".head." in n)


class TestTD3LossGeneric(TestTD3Loss):
    """The whole contract again, through the generic paths taken by modules that are not plain MLPs."""

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("policy_noise", 0.4)
        loss = TD3Loss(generic_deterministic_actor(keys), generic_critics(2, keys), action_spec=SPEC, **kwargs)
        assert not loss.critic_engine.fast and not loss.actor_engine.fast
        return loss
