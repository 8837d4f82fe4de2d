"""The pure math, against numbers worked out by hand."""

import math

import pytest
import torch

from cc_torchrl.objectives import functional as F


def test_td0_target_by_hand():
    reward = torch.tensor([1.0, -2.0, 0.5])
    terminated = torch.tensor([False, True, False])
    next_value = torch.tensor([10.0, 10.0, -4.0])
    # 1 + 0.9 * 10 = 10; -2 (terminal); 0.5 + 0.9 * -4 = -3.1
    torch.testing.assert_close(F.td0_target(reward, terminated, next_value, 0.9), torch.tensor([10.0, -2.0, -3.1]))


def test_td0_target_of_a_terminated_transition_is_its_reward_whatever_follows():
    out = F.td0_target(torch.tensor([1.5, 2.0]), torch.tensor([[1.0], [0.0]]).squeeze(-1),
                       torch.tensor([math.nan, 3.0]), 0.5)
    torch.testing.assert_close(out, torch.tensor([1.5, 3.5]))


def test_td0_target_broadcasts_over_a_pair_dimension():
    out = F.td0_target(torch.ones(3), torch.tensor([False, True, False]), torch.full((2, 3), 2.0), 0.5)
    torch.testing.assert_close(out, torch.tensor([[2.0, 1.0, 2.0], [2.0, 1.0, 2.0]]))


def test_smoothed_target_action_by_hand():
    action = torch.tensor([[0.9, -1.5], [0.0, 0.0]])
    noise = torch.tensor([[0.3, -0.8], [-0.7, 0.2]])
    low, high = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 0.5])
    # noise clipped to [-0.5, 0.5]: [0.3, -0.5], [-0.5, 0.2]; then bounds per dimension
    expected = torch.tensor([[1.0, -2.0], [-0.5, 0.2]])
    torch.testing.assert_close(F.smoothed_target_action(action, noise, 0.5, low, high), expected)


def test_smoothed_candidates_shapes_and_bounds():
    low, high = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 0.5])
    cand, eps = F.smoothed_candidates(torch.zeros(2, 7, 2), 50, 0.4, 0.5, low, high)
    assert cand.shape == eps.shape == (2, 7, 50, 2)
    assert (cand >= low).all() and (cand <= high).all()
    assert (eps.abs() > 0.5).any(), "the returned noise is the unclipped one"
    cand, _ = F.smoothed_candidates(torch.zeros(7, 2), 5, 0.0, 0.5, low, high)
    assert cand.shape == (7, 5, 2) and (cand == 0).all()


def test_gaussian_log_density_by_hand():
    eps = torch.tensor([[0.1, -0.2]])
    sigma = 0.2
    expected = sum(-0.5 * (e / sigma) ** 2 - math.log(sigma * math.sqrt(2 * math.pi)) for e in (0.1, -0.2))
    torch.testing.assert_close(F.gaussian_log_density(eps, sigma), torch.tensor([expected]))
    torch.testing.assert_close(F.gaussian_log_density(eps, 0.0), torch.zeros(1))


def test_softmax_operator_by_hand():
    q = torch.tensor([[1.0, 2.0, 4.0]])
    w = [math.exp(0.5 * (x - 4.0)) for x in (1.0, 2.0, 4.0)]
    expected = sum(wi * x for wi, x in zip(w, (1.0, 2.0, 4.0), strict=True)) / sum(w)
    torch.testing.assert_close(F.softmax_operator(q, 0.5), torch.tensor([expected]))


def test_softmax_operator_with_importance_sampling_by_hand():
    q = torch.tensor([1.0, 3.0])
    log_density = torch.log(torch.tensor([0.5, 2.0]))
    w = torch.tensor([math.exp(1.0 * (1 - 3)) / 0.5, 1.0 / 2.0])
    expected = (w * q).sum() / w.sum()
    torch.testing.assert_close(F.softmax_operator(q, 1.0, log_density), expected)


class TestSoftmaxOperatorProperties:
    q = torch.randn(6, 50, generator=torch.Generator().manual_seed(0))

    def test_beta_zero_is_the_mean(self):
        torch.testing.assert_close(F.softmax_operator(self.q, 0.0), self.q.mean(-1))

    def test_large_beta_is_the_max(self):
        torch.testing.assert_close(F.softmax_operator(self.q, 1e6), self.q.amax(-1))

    def test_between_mean_and_max_and_increasing_in_beta(self):
        values = torch.stack([F.softmax_operator(self.q, b) for b in (0.0, 0.5, 2.0, 10.0)])
        assert (values.diff(dim=0) >= -1e-6).all()
        assert (values[-1] <= self.q.amax(-1) + 1e-6).all()

    def test_equal_values(self):
        q = torch.full((3, 10), 7.25)
        torch.testing.assert_close(F.softmax_operator(q, 3.0), torch.full((3,), 7.25))

    @pytest.mark.parametrize("shift", [-100.0, 3.0, 1e3])
    def test_shift_equivariance(self, shift):
        torch.testing.assert_close(
            F.softmax_operator(self.q + shift, 0.7), F.softmax_operator(self.q, 0.7) + shift, atol=1e-4, rtol=1e-6
        )

    def test_constant_density_changes_nothing(self):
        log_density = torch.full_like(self.q, -3.7)
        torch.testing.assert_close(F.softmax_operator(self.q, 0.7, log_density), F.softmax_operator(self.q, 0.7))

    def test_finite_for_large_values_and_beta(self):
        q = 1e4 * torch.randn(4, 50, generator=torch.Generator().manual_seed(1))
        value = F.softmax_operator(q, 500.0)
        assert torch.isfinite(value).all()
        torch.testing.assert_close(value, q.amax(-1))


def test_effective_sample_size():
    assert float(F.effective_sample_size(torch.full((8,), 1 / 8))) == pytest.approx(8.0)
    assert float(F.effective_sample_size(torch.tensor([1.0, 0.0, 0.0]))) == pytest.approx(1.0)


def test_sac_soft_value_and_temperature_loss_by_hand():
    torch.testing.assert_close(F.sac_soft_value(torch.tensor([2.0]), torch.tensor([-1.5]), 0.2), torch.tensor([2.3]))
    log_alpha = torch.tensor(math.log(0.5), requires_grad=True)
    log_prob = torch.tensor([1.0, -3.0], requires_grad=True)
    per_sample = F.temperature_loss(log_alpha, log_prob, -2.0)
    torch.testing.assert_close(per_sample, -math.log(0.5) * torch.tensor([-1.0, -5.0]))
    per_sample.sum().backward()
    assert log_prob.grad is None, "log pi is a constant in the temperature loss"
    torch.testing.assert_close(log_alpha.grad, torch.tensor(6.0))


@pytest.mark.parametrize("bounds", [None, (torch.tensor([-1.0, -2.0, 0.0]), torch.tensor([1.0, 0.5, 3.0]))],
                         ids=["unit", "per-dimension"])
def test_tanh_normal_rsample_is_torchrls_tanh_normal(bounds):
    """The same draw and, to float rounding, the same numbers as TorchRL's TanhNormal, gradients too."""
    from torchrl.modules import TanhNormal
    from torchrl.modules.distributions.utils import rsample_and_log_prob

    g = torch.Generator().manual_seed(0)
    loc = (3 * torch.randn(64, 3, generator=g)).requires_grad_()  # some deep in the saturated tails
    scale = (0.05 + torch.rand(64, 3, generator=g)).requires_grad_()
    low, high = bounds if bounds is not None else (-torch.ones(3), torch.ones(3))
    torch.manual_seed(1)
    ref_action, ref_log_prob = rsample_and_log_prob(TanhNormal(loc=loc, scale=scale, low=low, high=high))
    ref_grads = torch.autograd.grad((ref_action.sum() + ref_log_prob.sum()), (loc, scale))
    torch.manual_seed(1)
    mid_half = () if bounds is None else ((high + low) / 2, (high - low) / 2)
    action, log_prob = F.tanh_normal_rsample(loc, scale, *mid_half)
    grads = torch.autograd.grad((action.sum() + log_prob.sum()), (loc, scale))
    torch.testing.assert_close(action, ref_action, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(log_prob, ref_log_prob, atol=1e-5, rtol=1e-6)
    for ours, theirs in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)
    assert ((action >= low) & (action <= high)).all()


@pytest.mark.parametrize("bounds", [None, (torch.tensor([-1.0, -2.0, 0.0]), torch.tensor([1.0, 0.5, 3.0]))],
                         ids=["unit", "per-dimension"])
def test_tanh_normal_rsample_action_is_torchrls_bit_for_bit(bounds):
    """Where the tanh does not saturate, the action is TorchRL's TanhNormal draw to the last bit (its operations, in its order)."""
    from torchrl.modules import TanhNormal
    from torchrl.modules.distributions.utils import rsample_and_log_prob

    g = torch.Generator().manual_seed(2)
    loc, scale = torch.randn(256, 3, generator=g), 0.05 + torch.rand(256, 3, generator=g)
    low, high = bounds if bounds is not None else (-torch.ones(3), torch.ones(3))
    torch.manual_seed(4)
    ref_action, _ = rsample_and_log_prob(TanhNormal(loc=loc, scale=scale, low=low, high=high))
    torch.manual_seed(4)
    action, _ = F.tanh_normal_rsample(loc, scale, *(() if bounds is None else ((high + low) / 2, (high - low) / 2)))
    assert torch.equal(action, ref_action)
    # a transposed location draws in TorchRL's (contiguous) order all the same
    torch.manual_seed(4)
    transposed, _ = F.tanh_normal_rsample(loc.t().contiguous().t(), scale, *(() if bounds is None else ((high + low) / 2, (high - low) / 2)))
    assert torch.equal(transposed, ref_action)


def test_tanh_normal_rsample_log_density_by_hand():
    """log N(u; mu, sigma) - log|d a / d u| for a = m + h tanh(u), written out for one draw."""
    loc, scale = torch.tensor([[0.3, -0.2]]), torch.tensor([[0.5, 1.5]])
    mid, half = torch.tensor([0.0, 1.0]), torch.tensor([1.0, 2.0])
    torch.manual_seed(3)
    action, log_prob = F.tanh_normal_rsample(loc, scale, mid, half)
    torch.manual_seed(3)
    u = loc + torch.randn(1, 2) * scale
    torch.testing.assert_close(action, mid + half * torch.tanh(u))
    normal = -0.5 * ((u - loc) / scale) ** 2 - torch.log(scale) - 0.5 * math.log(2 * math.pi)
    jacobian = torch.log(half * (1 - torch.tanh(u) ** 2))
    torch.testing.assert_close(log_prob, (normal - jacobian).sum(-1))
