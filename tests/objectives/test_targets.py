import pytest
import torch
from torchrl.objectives import SoftUpdate

from cc_torchrl.objectives import ForeachSoftUpdate, SACLoss, TD3Loss
from tests.objectives.helpers import SPEC, critics, deterministic_actor, stochastic_actor


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_foreach_soft_update_matches_torchrl(kind):
    def make():
        if kind == "td3":
            return TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
        return SACLoss(stochastic_actor(), critics(2), action_spec=SPEC)

    ours, theirs = make(), make()
    theirs.load_state_dict(ours.state_dict())
    updaters = [ForeachSoftUpdate(ours, tau=0.1), SoftUpdate(theirs, tau=0.1)]
    for step in range(3):
        for loss in (ours, theirs):
            with torch.no_grad():
                for i, p in enumerate(loss.parameters()):
                    p.add_(0.01 * (i + 1) * (step + 1))
        for updater in updaters:
            updater.step()
    a, b = ours.state_dict(), theirs.state_dict()
    assert a.keys() == b.keys()
    moved = 0
    for key in a:
        torch.testing.assert_close(a[key], b[key], atol=1e-7, rtol=0, msg=lambda m: f"{key}: {m}")
        moved += key.startswith("target_")
    assert moved


def test_foreach_soft_update_keeps_torchrl_checks():
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, delay_actor=False, delay_qvalue=False)
    with pytest.raises(RuntimeError, match="Did not find any target parameters"):
        ForeachSoftUpdate(loss, tau=0.1)


def test_foreach_soft_update_follows_tensors_swapped_by_load_state_dict():
    """``load_state_dict(assign=True)`` replaces the loss's tensors: the updater moves the new ones."""
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    other = TD3Loss(deterministic_actor(seed=5), critics(2, seed=6), action_spec=SPEC)
    updater = ForeachSoftUpdate(loss, tau=0.5)
    updater.step()  # the tensor lists are gathered now
    loss.load_state_dict(other.state_dict(), assign=True)
    target = loss.target_qvalue_network_params["module", "0", "weight"]
    source = loss.qvalue_network_params["module", "0", "weight"]
    with torch.no_grad():
        source.add_(1.0)
    expected = target + 0.5 * (source - target)
    updater.step()
    torch.testing.assert_close(loss.target_qvalue_network_params["module", "0", "weight"], expected)
