"""Which path each network runs on, and why: ``loss.network_paths``, ``repr(loss)``, cc-train's log.

Also the one cache the paths keep their prepared forms in: the loss's TorchRL ``_cache``, dropped by
TorchRL's ``_erase_cache`` alone.
"""

import copy

import pytest
import torch
from torch import nn
from torchrl.modules import MLP, ValueOperator

from cc_torchrl.objectives import DDPGLoss, ForeachSoftUpdate, SACLoss, SD3Loss, SD3Policy, TD3Loss
from tests.objectives.contract import seeded
from tests.objectives.helpers import (ACT_DIM, HIDDEN, OBS_DIM, SPEC, critics, deterministic_actor, make_batch,
                                      stochastic_actor)

RAW = "raw tensors"
LOSSES = {
    "ddpg": lambda critic: DDPGLoss(deterministic_actor(), critic),
    "td3": lambda critic: TD3Loss(deterministic_actor(), critic, action_spec=SPEC),
    "sac": lambda critic: SACLoss(stochastic_actor(), critic, action_spec=SPEC),
    "sd3": lambda critic: SD3Loss(deterministic_actor(), critic, action_spec=SPEC, num_samples=4),
}
CRITIC_KEY = {"ddpg": "value", "td3": "qvalue", "sac": "qvalue", "sd3": "qvalue"}


def layer_norm_critic():
    """The builders' critic with a LayerNorm after its first layer."""
    critic = critics(1)[0]
    critic.module.insert(1, nn.LayerNorm(HIDDEN[0]))
    return critic


@pytest.mark.parametrize("name", list(LOSSES))
def test_the_builders_networks_run_on_raw_tensors(name):
    loss = LOSSES[name](critics(1)[0])
    assert loss.network_paths == {"actor": RAW, CRITIC_KEY[name]: RAW}
    assert repr(loss).endswith(f"network_paths={loss.network_paths})")


@pytest.mark.parametrize("name", list(LOSSES))
def test_a_layer_norm_in_the_critic_names_the_module_path_and_why(name):
    loss = LOSSES[name](layer_norm_critic())
    paths = loss.network_paths
    assert paths["actor"] == RAW
    assert paths[CRITIC_KEY[name]].startswith("TensorDict modules: its MLP's layer 1 is a LayerNorm (")
    assert not loss.critic_engine.fast and loss.actor_engine.fast
    assert paths[CRITIC_KEY[name]] in repr(loss).splitlines()[-1]
    out = seeded(loss, make_batch())  # the module path computes the loss
    terms = [k for k in out.keys() if k.startswith("loss_")]
    assert len(terms) >= 2 and all(torch.isfinite(out[k]).all() for k in terms)


class _MyMLP(MLP):
    """A user's MLP, one subclass away from TorchRL's."""


@pytest.mark.parametrize(
    ("critic", "reason"),
    [
        (ValueOperator(_MyMLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=[8]), in_keys=["observation", "action"]),
         "its module is a _MyMLP, not a torchrl MLP (exactly)"),
        (ValueOperator(nn.Sequential(nn.Linear(OBS_DIM + ACT_DIM, 1)), in_keys=["observation", "action"]),
         "its module is a Sequential, not a torchrl MLP (exactly)"),
        (ValueOperator(MLP(in_features=OBS_DIM + ACT_DIM, out_features=1, num_cells=[8], activation_class=nn.Softplus),
                       in_keys=["observation", "action"]),
         "its MLP's layer 1 is a Softplus ("),
    ],
    ids=["mlp-subclass", "sequential", "softplus"],
)
def test_the_reason_names_what_keeps_a_user_module_off_the_raw_path(critic, reason):
    path = TD3Loss(deterministic_actor(), critic, action_spec=SPEC).network_paths["qvalue"]
    assert path.startswith(f"TensorDict modules: {reason}"), path


def test_the_actors_reasons():
    from tensordict.nn import TensorDictModule

    actor = TensorDictModule(nn.Sequential(MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[8]), nn.Hardtanh()),
                             in_keys=["observation"], out_keys=["action"])
    assert TD3Loss(actor, critics(2), action_spec=SPEC).network_paths["actor"] == (
        "TensorDict modules: its module is a Sequential, not nn.Sequential(MLP, nn.Tanh()) (exactly)")
    sac_actor = stochastic_actor()
    sac_actor.module[0].module[0].insert(1, nn.LayerNorm(HIDDEN[0]))
    assert SACLoss(sac_actor, critics(2), action_spec=SPEC).network_paths["actor"].startswith(
        "TensorDict modules: its MLP's layer 1 is a LayerNorm (")


def test_cc_train_logs_the_paths(tmp_path, caplog):
    from cc_torchrl.trainers.loop import train
    from tests.conftest import compose_config, tiny

    overrides = ["collector.total_frames=100", "collector.init_random_frames=50", "eval.every=100", "checkpoint.every=100"]
    with caplog.at_level("INFO", logger="cc_torchrl"):
        train(compose_config(tiny(overrides, "td3")), tmp_path)
    lines = [m for m in caplog.messages if "network paths" in m]
    assert lines == ["TD3Loss network paths: {'actor': 'raw tensors', 'qvalue': 'raw tensors'}"]


# -- the one cache -------------------------------------------------------------------------


def test_prepared_forms_are_torchrl_cache_entries():
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    updater = ForeachSoftUpdate(loss, tau=0.5)
    seeded(loss, make_batch())
    updater.step()
    kept = set(loss._cache)
    assert {"prepared_actor", "prepared_target_actor", "prepared_critic", "prepared_frozen_critic",
            "prepared_target_critic", updater._cache_name} <= kept
    loss._erase_cache()  # TorchRL's reset drops every one of them
    assert "_cache" not in vars(loss)


def test_updater_follows_tensors_replaced_behind_an_erase():
    """Tensors swapped in (as ``load_state_dict(assign=True)`` does) are moved once TorchRL's cache is erased."""
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    updater = ForeachSoftUpdate(loss, tau=0.5)
    updater.step()
    old = loss.target_qvalue_network_params["module", "0", "weight"]
    new = old.detach().clone() + 1.0
    loss.target_qvalue_network_params["module", "0", "weight"] = new
    loss._erase_cache()
    source = loss.qvalue_network_params["module", "0", "weight"]
    expected = new + 0.5 * (source.detach() - new)
    updater.step()
    torch.testing.assert_close(loss.target_qvalue_network_params["module", "0", "weight"], expected)


def test_sd3_policy_holds_the_loss_without_owning_it():
    loss = SD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, num_samples=4)
    policy = SD3Policy(loss)
    assert policy.loss is loss
    assert all(child is not loss for child in policy.modules())
    assert set(policy.state_dict()) == {f"actor_params.{k}" for k in loss.actor_network_params.flatten_keys(".").keys()} | {
        f"critic_params.{k}" for k in loss.critic_params.flatten_keys(".").keys()}
    td = make_batch().select("observation")
    acted = policy(td.clone())["action"]
    other = copy.deepcopy(policy)  # a copy acts with a copy of the loss, its parameters shared with it
    assert other.loss is not loss and other.actor_params is other.loss.actor_network_params
    torch.testing.assert_close(other(td.clone())["action"], acted)
