"""The fast paths hold the parameters' tensors between calls: they follow every way weights change."""

import pytest
import torch
from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss
from tests.objectives.contract import seeded
from tests.objectives.helpers import SPEC, critics, deterministic_actor, make_batch, stochastic_actor

TERMS = ("loss_actor", "loss_qvalue", "loss_value", "loss_alpha")


def make_loss(name: str, seed: int):
    if name == "ddpg":
        return DDPGLoss(deterministic_actor(seed=seed), critics(1, seed=seed + 1)[0])
    if name == "td3":
        return TD3Loss(deterministic_actor(seed=seed), critics(2, seed=seed + 1), action_spec=SPEC)
    if name == "sac":
        return SACLoss(stochastic_actor(seed=seed), critics(2, seed=seed + 1), action_spec=SPEC, alpha_init=0.5)
    return SD3Loss(deterministic_actor(seed=seed), critics(1, seed=seed + 1)[0], action_spec=SPEC, num_samples=4)


def terms(loss, batch):
    out = seeded(loss, batch.clone())
    return {k: out[k] for k in TERMS if k in out.keys()}


def assert_same(a, b):
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=0, rtol=0, msg=key)


@pytest.fixture(params=["ddpg", "td3", "sac", "sd3"])
def pair(request):
    """Two losses with different weights, each with a target updater, both run once (caches filled)."""
    losses = [make_loss(request.param, seed) for seed in (0, 10)]
    for loss in losses:
        SoftUpdate(loss, tau=0.5)
        terms(loss, make_batch())
    return losses


@pytest.mark.parametrize("assign", [False, True], ids=["copy", "assign"])
def test_load_state_dict_shows_through(pair, assign):
    ours, other = pair
    batch = make_batch(seed=4)
    before = terms(ours, batch)
    ours.load_state_dict(other.state_dict(), assign=assign)  # assign=True swaps the tensors themselves
    after = terms(ours, batch)
    assert_same(after, terms(other, batch))
    assert any(not torch.equal(before[k], after[k]) for k in before)


def test_in_place_updates_show_through(pair):
    """Optimizers and target updaters move the held tensors themselves."""
    loss, _ = pair
    batch = make_batch(seed=4)
    before = terms(loss, batch)
    with torch.no_grad():
        for p in loss.parameters():
            p.mul_(1.5)
    assert all(not torch.equal(before[k], v) for k, v in terms(loss, batch).items())


def test_dtype_and_device_moves_drop_the_held_tensors(pair, request):
    """After ``.double()`` the loss computes in float64, as a loss built in float64 does."""
    loss, _ = pair
    loss.double()
    name = request.node.callspec.params["pair"]
    fresh = make_loss(name, 0).double()
    SoftUpdate(fresh, tau=0.5)
    batch = make_batch(seed=4).double()
    out = terms(loss, batch)
    assert all(value.dtype == torch.float64 for value in out.values())
    assert_same(out, terms(fresh, batch))
