"""The update step: policy delay, priorities, SD3's sequential schedule."""

import math

import pytest
import torch
from torchrl.objectives import SoftUpdate

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.objectives import PairSoftUpdate, SACLoss, SD3Loss, TD3Loss
from cc_torchrl.trainers import UpdateStep
from cc_torchrl.trainers.builders import build_optimizers
from tests.objectives.helpers import SPEC, critics, deterministic_actor, make_batch, stochastic_actor

OPTIM = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}


def filled_buffer(kind="uniform"):
    rb = make_replay_buffer(kind, size=256, batch_size=16)
    rb.extend(make_batch(128, seed=1))
    return rb


def snapshot(params):
    return params.detach().clone()


def changed(before, after):
    return not all(torch.equal(a, b) for a, b in zip(before.values(True, True), after.values(True, True), strict=True))


def test_policy_delay_moves_actor_and_targets_only_on_actor_steps():
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    step = UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1), policy_delay=2)
    rb = filled_buffer()
    actor, target, critic = (snapshot(p) for p in (
        loss.actor_network_params, loss.target_qvalue_network_params, loss.qvalue_network_params))
    metrics = step(rb)
    assert "loss_actor" not in metrics.keys() and "loss_qvalue" in metrics.keys()
    assert changed(critic, loss.qvalue_network_params)
    assert not changed(actor, loss.actor_network_params)
    assert not changed(target, loss.target_qvalue_network_params)
    metrics = step(rb)
    assert "loss_actor" in metrics.keys()
    assert changed(actor, loss.actor_network_params)
    assert changed(target, loss.target_qvalue_network_params)


def test_prioritized_buffer_priorities_follow_the_td_error():
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    step = UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1), policy_delay=2)
    rb = filled_buffer("prioritized")
    before = torch.tensor([rb.sampler._sum_tree[i] for i in range(128)])
    step(rb)  # a critic-only step: the priorities must move all the same
    after = torch.tensor([rb.sampler._sum_tree[i] for i in range(128)])
    assert (before != after).any()
    assert (before == before[0]).all(), "fresh entries start at one common priority"


def test_sac_steps_the_temperature():
    loss = SACLoss(stochastic_actor(), critics(2), action_spec=SPEC)
    step = UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1))
    before = loss.log_alpha.detach().clone()
    metrics = step(filled_buffer())
    assert {"loss_alpha", "alpha", "entropy"} <= set(metrics.keys())
    assert not torch.equal(before, loss.log_alpha.detach())


def test_sd3_sequential_runs_pair_one_then_pair_two_on_fresh_batches():
    loss = SD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC, num_samples=4)
    updater = PairSoftUpdate(loss, tau=0.1)
    pairs, batches = [], []
    original = updater.step
    updater.step = lambda pair=None: (pairs.append(pair), original(pair=pair))
    step = UpdateStep(loss, build_optimizers(loss, OPTIM), updater, sequential=True)
    rb = filled_buffer()
    sample = rb.sample
    rb.sample = lambda: batches.append(sample()) or batches[-1]
    step(rb)
    assert pairs == [0, 1]
    assert len(batches) == 2 and not torch.equal(batches[0]["index"], batches[1]["index"])


@pytest.mark.parametrize(
    "kwargs, match",
    [({"policy_delay": 0}, "policy_delay=0"), ({"max_grad_norm": -1.0}, "max_grad_norm=-1.0"),
     ({"sequential": True}, "sequential=True")],
)
def test_bad_settings_are_named(kwargs, match):
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    with pytest.raises(ValueError, match=match):
        UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1), **kwargs)


def test_compiled_update_matches_eager():
    torch.manual_seed(0)
    eager_loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, policy_noise=0.0)
    compiled_loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, policy_noise=0.0)
    compiled_loss.load_state_dict(eager_loss.state_dict())
    steps = [UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1), compile=flag)
             for loss, flag in ((eager_loss, False), (compiled_loss, True))]
    batch = make_batch(64, seed=3)
    for _ in range(2):
        out = [step._value_loss(batch.clone())[0] for step in steps]
        torch.testing.assert_close(out[0], out[1], atol=1e-5, rtol=1e-5)
        out = [step._actor_loss(batch.clone())[0] for step in steps]
        torch.testing.assert_close(out[0], out[1], atol=1e-5, rtol=1e-5)


class OneBatch:
    def __init__(self, batch):
        self.batch = batch

    def sample(self):
        return self.batch.clone()


def test_sac_update_is_the_three_separate_steps():
    """The actor and the temperature share one backward pass: the same update as one pass each."""
    losses = [SACLoss(stochastic_actor(), critics(2), action_spec=SPEC) for _ in range(2)]
    optimizers = [build_optimizers(loss, OPTIM) for loss in losses]
    updaters = [SoftUpdate(loss, tau=0.1) for loss in losses]
    step = UpdateStep(losses[0], optimizers[0], updaters[0])
    manual, opts = losses[1], optimizers[1]
    batch = make_batch(32, seed=5)
    for _ in range(3):
        torch.manual_seed(0)
        step(OneBatch(batch))
        torch.manual_seed(0)
        td = batch.clone()
        opts["critic"].zero_grad()
        manual.value_loss(td)[0].backward()
        opts["critic"].step()
        loss_actor, meta = manual.actor_loss(td)
        opts["actor"].zero_grad()
        loss_actor.backward()
        opts["actor"].step()
        loss_alpha, _ = manual.alpha_loss(meta["log_prob"], td)
        opts["alpha"].zero_grad()
        loss_alpha.backward()
        opts["alpha"].step()
        updaters[1].step()
    for (key, ours), theirs in zip(losses[0].state_dict().items(), losses[1].state_dict().values(), strict=True):
        torch.testing.assert_close(ours, theirs, atol=1e-6, rtol=1e-6, msg=key)
    assert not torch.equal(losses[0].log_alpha, SACLoss(stochastic_actor(), critics(2), action_spec=SPEC).log_alpha)


def test_compiled_sac_update_matches_eager():
    """Whole steps (one backward for actor and temperature), compiled against eager."""
    losses = [SACLoss(stochastic_actor(), critics(2), action_spec=SPEC) for _ in range(2)]
    steps = [UpdateStep(loss, build_optimizers(loss, OPTIM), SoftUpdate(loss, tau=0.1), compile=flag)
             for loss, flag in zip(losses, (False, True), strict=True)]
    batch = make_batch(32, seed=5)
    with torch._inductor.config.patch(fallback_random=True):  # the compiled graphs draw eager's noise
        for _ in range(2):
            for step in steps:
                torch.manual_seed(0)
                step(OneBatch(batch))
    for (key, eager), compiled in zip(losses[0].state_dict().items(), losses[1].state_dict().values(), strict=True):
        torch.testing.assert_close(compiled, eager, atol=1e-5, rtol=1e-5, msg=key)


@pytest.mark.parametrize("loss, grad, finite", [
    (1.0, 1.0, True), (-0.0, 0.0, True), (math.nan, 1.0, False), (-math.inf, 1.0, False),
    (1.0, math.inf, False), (1.0, math.nan, False)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_finiteness_check(loss, grad, finite, dtype):
    from cc_torchrl.trainers.update import _all_finite

    grads = [torch.ones(3, dtype=dtype), torch.tensor([[0.5, grad]], dtype=dtype)]
    assert bool(_all_finite(torch.tensor(loss, dtype=dtype), grads)) is finite
    assert bool(_all_finite(torch.tensor(loss, dtype=dtype), [])) is math.isfinite(loss)
    assert grads[1][0, 0] == 0.5, "the gradients are left as they are"
