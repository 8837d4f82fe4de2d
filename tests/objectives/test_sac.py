import math

import pytest
import torch
from torchrl.data import Bounded
from torchrl.objectives import SACLoss as TorchRLSACLoss

from cc_torchrl.modules import make_tanh_normal_actor
from cc_torchrl.objectives import SACLoss
from tests.objectives.contract import LossContract, seeded
from tests.objectives.helpers import (
    ACT_DIM,
    DEFAULT_KEYS,
    HIDDEN,
    OBS_DIM,
    SPEC,
    columns,
    critics,
    generic_critics,
    generic_stochastic_actor,
    make_batch,
    raw_critic,
    raw_tanh_normal,
    stochastic_actor,
)


class TestSACLoss(LossContract):
    extra_loss_keys = ("loss_alpha",)
    extra_diagnostics = ("q_gap", "alpha", "entropy", "log_std_mean")

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("alpha_init", 0.5)
        if kwargs.get("reduction") == "none":
            kwargs.setdefault("scalar_output_mode", "exclude")
        loss = SACLoss(stochastic_actor(keys), critics(2, keys), action_spec=SPEC, **kwargs)
        if keys is DEFAULT_KEYS:
            assert loss.critic_engine.fast and loss.actor_engine.fast
        return loss

    def reference(self, loss, td, seed):
        obs, action, reward, term, next_obs = columns(td)
        gamma = float(loss.value_estimator.gamma)
        log_alpha = loss.log_alpha.detach()
        alpha = log_alpha.exp()
        torch.manual_seed(seed)
        eps_next = torch.randn(obs.shape[0], ACT_DIM)  # the critic's target is drawn first
        eps = torch.randn(obs.shape[0], ACT_DIM)
        next_action, next_log_prob = raw_tanh_normal(loss, next_obs, eps_next)
        next_q = [raw_critic(loss, next_obs, next_action, member=i, target=True) for i in range(2)]
        next_value = torch.minimum(*next_q) - alpha * next_log_prob
        target = reward + gamma * (1 - term) * next_value
        new_action, log_prob = raw_tanh_normal(loss, obs, eps)
        q_new = torch.minimum(*[raw_critic(loss, obs, new_action, member=i) for i in range(2)])
        return {
            "target_value": target,
            "next_state_value": next_value,
            "loss_qvalue": sum(((raw_critic(loss, obs, action, member=i) - target) ** 2).mean() for i in range(2)),
            "loss_actor": (alpha * log_prob - q_new).mean(),
            "loss_alpha": (-log_alpha * (log_prob + float(loss.target_entropy))).mean(),
            "entropy": -log_prob.mean(),
            "alpha": alpha,
        }


def test_defaults_follow_the_paper():
    loss = SACLoss(stochastic_actor(), critics(1)[0], action_spec=SPEC)
    assert loss.loss_function == "l2" and loss.num_qvalue_nets == 2
    assert float(loss.alpha) == pytest.approx(1.0)
    assert float(loss.target_entropy) == -ACT_DIM
    assert not loss.delay_actor and loss.delay_qvalue


def test_target_entropy_from_the_actor_spec_or_a_number():
    assert float(SACLoss(stochastic_actor(), critics(2)).target_entropy) == -ACT_DIM
    assert float(SACLoss(stochastic_actor(), critics(2), target_entropy=-0.5).target_entropy) == -0.5


@pytest.mark.parametrize("entropy_target, alpha_moves", [(-10.0, "down"), (10.0, "up")])
def test_temperature_moves_toward_the_target_entropy(entropy_target, alpha_moves):
    loss = SACLoss(stochastic_actor(), critics(2), target_entropy=entropy_target, alpha_init=0.5)
    out = seeded(loss, make_batch())
    out["loss_alpha"].backward()
    # d loss_alpha / d log_alpha = -(E[log pi] + target) = entropy - target
    expected_grad = out["entropy"] - entropy_target
    torch.testing.assert_close(loss.log_alpha.grad, expected_grad, atol=1e-5, rtol=1e-5)
    with torch.no_grad():
        loss.log_alpha -= 0.1 * loss.log_alpha.grad
    assert (float(loss.alpha) < 0.5) == (alpha_moves == "down")


def test_fixed_alpha_has_no_temperature_parameter():
    loss = SACLoss(stochastic_actor(), critics(2), fixed_alpha=True, alpha_init=0.2)
    assert "log_alpha" not in dict(loss.named_parameters())
    assert "log_alpha" in loss.state_dict()
    out = seeded(loss, make_batch())
    assert not out["loss_alpha"].requires_grad
    assert float(out["alpha"]) == pytest.approx(0.2)


def test_alpha_clamps():
    loss = SACLoss(stochastic_actor(), critics(2), min_alpha=0.1, max_alpha=2.0)
    with torch.no_grad():
        loss.log_alpha.fill_(math.log(50.0))
    assert float(loss.alpha) == pytest.approx(2.0)
    with torch.no_grad():
        loss.log_alpha.fill_(math.log(1e-4))
    assert float(loss.alpha) == pytest.approx(0.1)


def test_alpha_survives_a_state_dict_round_trip():
    loss = SACLoss(stochastic_actor(), critics(2))
    with torch.no_grad():
        loss.log_alpha.fill_(-1.234)
    other = SACLoss(stochastic_actor(), critics(2))
    other.load_state_dict(loss.state_dict())
    assert float(other.log_alpha.detach()) == pytest.approx(-1.234)


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"alpha_init": 0.0}, "alpha_init=0.0"),
        ({"alpha_init": -1.0}, "alpha_init=-1.0"),
        ({"min_alpha": 0.5, "max_alpha": 0.1}, "min_alpha=0.5"),
        ({"max_alpha": -1.0}, "max_alpha=-1.0"),
        ({"target_entropy": "high"}, "target_entropy='high'"),
    ],
)
def test_bad_temperature_settings_are_named(bad, field):
    with pytest.raises(ValueError, match=field):
        SACLoss(stochastic_actor(), critics(2), **bad)


@pytest.mark.parametrize("unit_bounds", [False, True], ids=["per-dimension bounds", "bounds of one"])
def test_matches_torchrl_sac(unit_bounds):
    spec = Bounded(-torch.ones(ACT_DIM), torch.ones(ACT_DIM), (ACT_DIM,)) if unit_bounds else SPEC
    torch.manual_seed(0)
    actor = make_tanh_normal_actor(OBS_DIM, spec, hidden_sizes=HIDDEN) if unit_bounds else stochastic_actor()
    qs = critics(2)
    kwargs = dict(action_spec=spec, loss_function="l2", alpha_init=0.5)
    ours, theirs = SACLoss(actor, qs, **kwargs), TorchRLSACLoss(actor, qs, num_qvalue_nets=2, **kwargs)
    td = make_batch()
    # both draw the next-state action first, then the current one: one seed, the same samples
    out, ref = seeded(ours, td.clone()), seeded(theirs, td.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
        torch.testing.assert_close(out[key], ref[key], atol=1e-6, rtol=1e-6)


class TestSACLossGeneric(TestSACLoss):
    """The whole contract again, through the generic paths taken by modules that are not plain MLPs."""

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        kwargs.setdefault("alpha_init", 0.5)
        if kwargs.get("reduction") == "none":
            kwargs.setdefault("scalar_output_mode", "exclude")
        loss = SACLoss(generic_stochastic_actor(keys), generic_critics(2, keys), action_spec=SPEC, **kwargs)
        assert not loss.critic_engine.fast and not loss.actor_engine.fast
        return loss


def test_renamed_keys_keep_the_fast_paths():
    from tests.objectives.helpers import RENAMED_KEYS

    loss = SACLoss(stochastic_actor(RENAMED_KEYS), critics(2, RENAMED_KEYS), action_spec=SPEC)
    # the action key comes from the actor's sample key, as in TorchRL
    assert loss.tensor_keys.action == RENAMED_KEYS["action"] and loss.actor_engine.fast
    loss.set_keys(state_action_value=RENAMED_KEYS["state_action_value"])
    assert loss.actor_engine.fast and loss.critic_engine.fast


def test_an_extractor_whose_clamp_matters_matches_torchrl():
    """A NormalParamExtractor with another mapping and a high floor: its clamp is kept on the fast path."""
    from tensordict.nn import NormalParamExtractor

    torch.manual_seed(0)
    actor = stochastic_actor()
    actor.module[0].module[1] = NormalParamExtractor(scale_mapping="exp", scale_lb=1.2)
    qs = critics(2)
    ours = SACLoss(actor, qs, action_spec=SPEC, loss_function="l2", alpha_init=0.5)
    theirs = TorchRLSACLoss(actor, qs, action_spec=SPEC, loss_function="l2", alpha_init=0.5, num_qvalue_nets=2)
    assert ours.actor_engine.fast and ours.actor_engine.clamp_scale
    td = make_batch()
    out, ref = seeded(ours, td.clone()), seeded(theirs, td.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        torch.testing.assert_close(out[key], ref[key], atol=1e-6, rtol=1e-6)
    assert not SACLoss(stochastic_actor(), critics(2), action_spec=SPEC).actor_engine.clamp_scale  # the default: a no-op
