"""The metadata of ``value_loss`` / ``actor_loss`` holds every entry TorchRL's loss returns there.

Each loss is built beside TorchRL's on the same modules and both are run on one batch with one
seed (both draw their noise with the same calls): every entry of TorchRL's metadata must be in
ours under the same name, with the same shape and, as they mean the same, the same values. The
one documented exception is TD3's ``state_action_value_actor`` (docs: "Differences from
TorchRL's losses"). TorchRL's trainers read these entries: ``TD3Trainer`` the ``td_error`` of
``value_loss``.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.objectives import DDPGLoss as TorchRLDDPGLoss
from torchrl.objectives import SACLoss as TorchRLSACLoss
from torchrl.objectives import TD3Loss as TorchRLTD3Loss

from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss
from tests.objectives.contract import perturb_targets, seeded
from tests.objectives.helpers import BATCH, SPEC, critics, deterministic_actor, make_batch, stochastic_actor

#: TorchRL's entries whose shape or value differ on purpose: ``(loss, method, entry)``.
EXCEPTIONS = {("TD3", "actor", "state_action_value_actor")}


def pair(name: str):
    """Ours and TorchRL's loss of ``name`` on the same modules, with the same targets and discount."""
    if name == "DDPG":
        actor, critic = deterministic_actor(), critics(1)[0]
        ours = DDPGLoss(actor, critic)
        theirs = TorchRLDDPGLoss(actor, critic, delay_actor=True, delay_value=True, loss_function="l2")
    elif name == "TD3":
        actor, qs = deterministic_actor(), critics(2)
        ours = TD3Loss(actor, qs, action_spec=SPEC)
        theirs = TorchRLTD3Loss(actor, qs, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
    else:
        actor, qs = stochastic_actor(), critics(2)
        ours = SACLoss(actor, qs, action_spec=SPEC)
        theirs = TorchRLSACLoss(actor, qs, action_spec=SPEC, num_qvalue_nets=2, loss_function="l2")
    for loss in (ours, theirs):
        loss.make_value_estimator(gamma=0.9)
    perturb_targets(theirs)  # one perturbation, copied to ours: both read the same targets
    result = ours.load_state_dict(theirs.state_dict(), strict=False)
    # only buffers kept under other names (the action bounds, TD3's noise scales) are not copied
    assert all(key in ("action_low", "action_high", "policy_noise", "noise_clip") for key in result.missing_keys), result
    return ours, theirs


#: TorchRL's name of each method: ``(ours, theirs)`` per loss and role.
METHODS = {
    "DDPG": {"value": ("value_loss", "loss_value"), "actor": ("actor_loss", "loss_actor")},
    "TD3": {"value": ("value_loss", "value_loss"), "actor": ("actor_loss", "actor_loss")},
    "SAC": {"value": ("value_loss", "qvalue_v2_loss"), "actor": ("actor_loss", "actor_loss")},
}


@pytest.mark.parametrize("role", ["value", "actor"])
@pytest.mark.parametrize("name", list(METHODS))
def test_metadata_holds_torchrl_entries(name, role):
    ours, theirs = pair(name)
    ours_method, theirs_method = METHODS[name][role]
    td = make_batch()
    _, mine = seeded(getattr(ours, ours_method), td.clone(), seed=5)
    _, ref = seeded(getattr(theirs, theirs_method), td.clone(), seed=5)
    missing = sorted(set(ref) - set(mine))
    assert not missing, f"{name} {ours_method}: TorchRL's entries {missing} are missing; ours are {sorted(mine)}"
    for key, expected in ref.items():
        got = mine[key]
        assert not got.requires_grad, f"{name} {ours_method}: {key} is not detached"
        if (name, role, key) in EXCEPTIONS:
            continue
        assert got.shape == expected.shape, f"{name} {ours_method}: {key} has shape {tuple(got.shape)}, TorchRL's {tuple(expected.shape)}"
        torch.testing.assert_close(got, expected.detach(), atol=1e-5, rtol=1e-5, msg=lambda m: f"{name} {key}: {m}")


def test_td3_state_action_value_actor_is_the_mean_of_torchrl_first_critic():
    # the documented exception: the mean of Q_1(s, pi(s)), where TorchRL returns every critic's per sample
    ours, theirs = pair("TD3")
    td = make_batch()
    _, mine = ours.actor_loss(td.clone())
    _, ref = theirs.actor_loss(td.clone())
    assert ref["state_action_value_actor"].shape == (2, BATCH) and mine["state_action_value_actor"].shape == ()
    torch.testing.assert_close(mine["state_action_value_actor"], ref["state_action_value_actor"][0].mean())


@pytest.mark.parametrize("name", ["DDPG", "TD3"])
def test_td_error_is_torchrl_squared_error_per_critic(name):
    # TorchRL's DDPG and TD3 name the squared error td_error (the priority written stays |Q - y|)
    ours, _ = pair(name)
    td = make_batch()
    _, meta = ours.value_loss(td)
    pred = meta["pred_value"]
    torch.testing.assert_close(meta["td_error"], (pred - meta["target_value"]).square())
    torch.testing.assert_close(td["td_error"], (pred - meta["target_value"]).abs().reshape(-1, BATCH).amax(0))


def test_sac_td_error_is_the_priority_written():
    ours, _ = pair("SAC")
    td = make_batch()
    _, meta = ours.value_loss(td)
    assert meta["td_error"].shape == (BATCH,)
    torch.testing.assert_close(meta["td_error"], td["td_error"])


def test_sac_alpha_loss_has_no_torchrl_metadata_to_mirror():
    # TorchRL's alpha_loss returns the bare per-sample loss; should it return metadata, ours must hold it
    _, theirs = pair("SAC")
    assert isinstance(theirs.alpha_loss(torch.zeros(BATCH)), torch.Tensor)


def test_sd3_value_metadata_follows_torchrl_td3():
    # SD3 follows TD3's surface: TorchRL TD3's value_loss entries, one row per critic of its pair
    sd3 = SD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, num_samples=4)
    sd3.make_value_estimator(gamma=0.9)
    _, td3 = pair("TD3")
    td = make_batch()
    _, meta = sd3.value_loss(td.clone())
    _, ref = td3.value_loss(td.clone())
    missing = sorted(set(ref) - set(meta))
    assert not missing, f"SD3 value_loss: TorchRL TD3's entries {missing} are missing"
    for key in ref:
        assert meta[key].shape == (2, BATCH) and not meta[key].requires_grad, (key, tuple(meta[key].shape))
    torch.testing.assert_close(meta["td_error"], (meta["pred_value"] - meta["target_value"]).square())
    # what TD3Trainer writes as the priority with a prioritized buffer
    assert meta["td_error"].max(0)[0].shape == (BATCH,)
