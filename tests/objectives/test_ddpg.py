import torch
from torchrl.objectives import DDPGLoss as TorchRLDDPGLoss

from cc_torchrl.objectives import DDPGLoss
from tests.objectives.contract import LossContract, seeded
from tests.objectives.helpers import (
    DEFAULT_KEYS,
    columns,
    critics,
    deterministic_actor,
    generic_critics,
    generic_deterministic_actor,
    make_batch,
    raw_actor,
    raw_critic,
)


class TestDDPGLoss(LossContract):
    critic_loss_key = "loss_value"

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        return DDPGLoss(deterministic_actor(keys), critics(1, keys)[0], **kwargs)

    def reference(self, loss, td, seed):
        obs, action, reward, term, next_obs = columns(td)
        gamma = float(loss.value_estimator.gamma)
        next_value = raw_critic(loss, next_obs, raw_actor(loss, next_obs, target=True), member=0, target=True)
        target = reward + gamma * (1 - term) * next_value
        q = raw_critic(loss, obs, action, member=0)
        return {
            "target_value": target,
            "next_state_value": next_value,
            "loss_value": ((q - target) ** 2).mean(),
            "loss_actor": -raw_critic(loss, obs, raw_actor(loss, obs), member=0).mean(),
        }


def test_defaults_follow_the_paper():
    loss = DDPGLoss(deterministic_actor(), critics(1)[0])
    assert loss.delay_actor and loss.delay_value and loss.loss_function == "l2"
    assert hasattr(loss, "target_actor_network_params")


def _grads(loss, out, key):
    params = dict(loss.named_parameters())
    grads = torch.autograd.grad(out[key], list(params.values()), allow_unused=True)
    return {n: g for n, g in zip(params, grads, strict=True) if g is not None}


def test_matches_torchrl_ddpg():
    actor, critic = deterministic_actor(), critics(1)[0]
    ours = DDPGLoss(actor, critic)
    theirs = TorchRLDDPGLoss(actor, critic, delay_actor=True, delay_value=True, loss_function="l2")
    td = make_batch()
    out, ref = seeded(ours, td.clone()), seeded(theirs, td.clone())
    for key in ("loss_actor", "loss_value"):
        torch.testing.assert_close(out[key], ref[key], atol=1e-6, rtol=1e-6)
        ours_g, theirs_g = _grads(ours, out, key), _grads(theirs, ref, key)
        assert ours_g.keys() == theirs_g.keys()
        for name, grad in ours_g.items():
            torch.testing.assert_close(grad.reshape(theirs_g[name].shape), theirs_g[name], atol=1e-6, rtol=1e-5)


class TestDDPGLossGeneric(TestDDPGLoss):
    """The whole contract again, through the generic paths taken by modules that are not plain MLPs."""

    def make_loss(self, keys=DEFAULT_KEYS, **kwargs):
        loss = DDPGLoss(generic_deterministic_actor(keys), generic_critics(1, keys)[0], **kwargs)
        assert not loss.critic_engine.fast and not loss.actor_engine.fast
        return loss
