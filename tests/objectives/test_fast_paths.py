"""The fast paths hold the parameters' tensors between calls: they follow every way weights change."""

import pytest
import torch
from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives import DDPGLoss, SD3Loss, TD3Loss
from tests.objectives.contract import seeded
from tests.objectives.helpers import make_batch
from tests.trainers.helpers import make_loss

TERMS = ("loss_actor", "loss_qvalue", "loss_value", "loss_alpha")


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
    losses = [make_loss(request.param, seed, alpha_init=0.5) for seed in (0, 10)]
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
    fresh = make_loss(name, 0, alpha_init=0.5).double()
    SoftUpdate(fresh, tau=0.5)
    batch = make_batch(seed=4).double()
    out = terms(loss, batch)
    assert all(value.dtype == torch.float64 for value in out.values())
    assert_same(out, terms(fresh, batch))


def user_modules(name: str, seed: int = 0):
    """The modules TorchRL's examples build: ``tanh`` of an MLP actor, ``ValueOperator(MLP)`` critics."""
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.modules import MLP, ValueOperator

    from tests.objectives.helpers import ACT_DIM, OBS_DIM

    torch.manual_seed(seed)
    actor = TensorDictModule(
        nn.Sequential(MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[16, 16]), nn.Tanh()),
        in_keys=["observation"], out_keys=["action"],
    )
    critic = ValueOperator(MLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=[16, 16]),
                           in_keys=["observation", "action"])
    spec = {} if name == "ddpg" else {"bounds": (-1.0, 1.0)}
    cls = {"ddpg": DDPGLoss, "td3": TD3Loss, "sd3": SD3Loss}[name]
    extra = {"num_samples": 4} if name == "sd3" else {}
    return cls(actor, critic, **spec, **extra)


@pytest.mark.parametrize("name", ["ddpg", "td3", "sd3"])
def test_the_modules_torchrl_users_write_take_the_fast_paths(name):
    fast, generic = user_modules(name), user_modules(name)
    assert fast.actor_engine.fast and fast.critic_engine.fast
    generic.actor_engine.fast = generic.critic_engine.fast = False  # the module (vmap) paths
    for loss in (fast, generic):
        perturb = torch.Generator().manual_seed(3)
        with torch.no_grad():
            for p in loss.parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=perturb))
    batch = make_batch(seed=2)
    a, b = terms(fast, batch), terms(generic, batch)
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=1e-5, rtol=1e-5, msg=key)
