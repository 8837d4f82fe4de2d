"""TorchRL's own config-driven trainers run cc_torchrl's losses, selected by one override.

The configs below are TorchRL's trainer-script configs (``sota-implementations/*_trainer``)
shrunk to Pendulum: every node comes from TorchRL's ConfigStore (its ``env``, ``network``,
``model``, ``collector``, ``replay_buffer``, ``trainer`` ... groups), the loss from
``loss@loss: <TorchRL's option>``, and the test picks ours with ``loss=cc_<name>`` as a user
would on the command line. Composing goes through Hydra itself, so the plugin
(``hydra_plugins.cc_torchrl_trainers``) is found the way TorchRL's scripts find it.

TorchRL's config system fills Hydra's process-wide ConfigStore when it is imported, and its
``loss/td3`` and the like would then be matched against ``cc-train``'s YAML options of the
same names by every later composition in the process: the module imports it inside a fixture
that puts the store back as it found it.
"""

from __future__ import annotations

import importlib
import math

import pytest
import torch
from hydra import compose, initialize_config_dir, initialize_config_module
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.core.plugins import Plugins
from hydra.errors import ConfigCompositionException, InstantiationException
from hydra.plugins.search_path_plugin import SearchPathPlugin
from hydra.utils import instantiate
from omegaconf import OmegaConf

import hydra_plugins.cc_torchrl_trainers as plugin
from cc_torchrl.objectives import DDPGLoss, SACLoss, SD3Loss, TD3Loss


def _entries(repo: dict, prefix: tuple = ()):
    """``(path, node)`` of every config in a ConfigStore repository (nested dicts of groups)."""
    for key, value in repo.items():
        if isinstance(value, dict):
            yield from _entries(value, (*prefix, key))
        else:
            yield (*prefix, key), value


def _prune(repo: dict, keep: set, prefix: tuple = ()) -> None:
    """Remove the groups left empty that ``keep`` (the groups there before) does not hold."""
    for key in list(repo):
        if isinstance(repo[key], dict):
            _prune(repo[key], keep, (*prefix, key))
            if not repo[key] and (*prefix, key) not in keep:
                del repo[key]


@pytest.fixture(scope="module", autouse=True)
def torchrl_configs():
    """TorchRL's groups in the ConfigStore, as its trainer scripts import them, for this module's tests only.

    What TorchRL's import stores is taken out again afterwards (anything stored meanwhile by
    others, Hydra's plugins included, stays).
    """
    Plugins.instance()  # the plugin scan, which stores the plugins' configs, is done before
    store = ConfigStore.instance()
    before = dict(_entries(store.repo))
    groups = {path[:i] for path in before for i in range(1, len(path))}
    configs = importlib.import_module(plugin.TORCHRL_CONFIGS)
    if "td3.yaml" not in store.repo.get("loss", {}):  # imported before, and taken out of the store since
        configs._register_configs()
    added = {path: node for path, node in _entries(store.repo) if before.get(path) is not node}
    yield
    for path, node in added.items():
        parent = store.repo
        for key in path[:-1]:
            parent = parent[key]
        if parent.get(path[-1]) is node:
            if path in before:
                parent[path[-1]] = before[path]
            else:
                del parent[path[-1]]
    _prune(store.repo, groups)

# TorchRL's trainers warn about themselves, whatever the loss: they are prototypes, and the
# DDPG and SAC ones still register their optimizer and priority update as hooks
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*Trainer is an experimental/prototype feature:UserWarning"),
    pytest.mark.filterwarnings("ignore:The '(optimizer|post_loss)' hook stage will be replaced:FutureWarning"),
]

FRAMES, PER_BATCH = 300, 100


def _deterministic(body: dict) -> dict:
    """The deterministic actor and critic of TorchRL's td3_trainer and ddpg_trainer configs, on Pendulum."""
    body["policy_module1"] = {"module": "${networks.policy_network}", "in_keys": ["observation"], "out_keys": ["param"]}
    body["policy_module2"] = {"in_keys": ["param"], "out_keys": ["action"], "low": -2.0, "high": 2.0}
    body["models"] = {
        "policy_model": {"modules": ["${policy_module1}", "${policy_module2}"]},
        "qvalue_model": {"network": "${networks.qvalue_network}", "in_keys": ["observation", "action"],
                         "out_keys": ["state_action_value"]},
    }
    return body


def primary(name: str) -> dict:
    """TorchRL's ``<name>_trainer`` config (``loss@loss: <name>``) on Pendulum, a few hundred frames."""
    defaults = [
        "network@networks.policy_network: mlp",
        "network@networks.qvalue_network: mlp",
        "env@training_env: transformed_env",
        "env@training_env.base_env: gym",
        "transform@transform0: init_tracker",
        "transform@transform1: double_to_float",
        "transform@transform2: reward_sum",
        "transform@training_env.transform: compose",
        "replay_buffer@replay_buffer: tensordict",
        "storage@replay_buffer.storage: lazy_tensor",
        "sampler@replay_buffer.sampler: random",
        "writer@replay_buffer.writer: round_robin",
        "collector@collector: sync",
        "target_net_updater@target_net_updater: soft",
        "optimizer@optimizer: adam",
        f"trainer@trainer: {name}",
        f"loss@loss: {name}",
    ]
    body = {
        "networks": {
            "policy_network": {"in_features": 3, "out_features": 2 if name == "sac" else 1, "num_cells": [32, 32]},
            "qvalue_network": {"in_features": 4, "out_features": 1, "num_cells": [32, 32]},
        },
        "transform0": {"init_key": "is_init"},
        "transform1": {"in_keys": None, "out_keys": None},
        "transform2": {"in_keys": ["reward"], "out_keys": ["reward_sum"]},
        "training_env": {"base_env": {"env_name": "Pendulum-v1"},
                         "transform": {"transforms": ["${transform0}", "${transform1}", "${transform2}"]},
                         "_partial_": True},
        "collector": {"create_env_fn": "${training_env}", "total_frames": FRAMES, "frames_per_batch": PER_BATCH,
                      "init_random_frames": PER_BATCH, "_partial_": True},
        "replay_buffer": {"batch_size": 32, "storage": {"max_size": 1000}},
        "target_net_updater": {"tau": 0.05},
        "optimizer": {"lr": 1.0e-3},
        "trainer": {"collector": "${collector}", "optimizer": "${optimizer}", "replay_buffer": "${replay_buffer}",
                    "target_net_updater": "${target_net_updater}", "loss_module": "${loss}", "logger": None,
                    "save_trainer_file": None, "total_frames": "${collector.total_frames}",
                    "optim_steps_per_batch": 4, "progress_bar": False, "seed": 0},
    }
    if name == "td3":
        # the loss is a partial the trainer completes (networks, action spec), as in TorchRL's td3_trainer
        defaults[2:2] = ["network@policy_module1: tensordict_module", "model@policy_module2: tanh_module",
                         "network@models.policy_model: tensordict_sequential", "model@models.qvalue_model: value",
                         "exploration@exploration_module: additive_gaussian"]
        _deterministic(body)
        body["exploration_module"] = {"sigma_init": 1.0, "sigma_end": 1.0, "mean": 0.0, "std": 0.2}
        body["loss"] = {"_partial_": True}
        body["trainer"].update(actor_network="${models.policy_model}", qvalue_network="${models.qvalue_model}",
                               exploration_module="${exploration_module}", value_estimator_gamma=0.99,
                               policy_update_delay=2)
    elif name == "ddpg":
        # the loss is built from the networks in the config, as in TorchRL's ddpg_trainer
        defaults[2:2] = ["network@policy_module1: tensordict_module", "model@policy_module2: tanh_module",
                         "network@models.policy_model: tensordict_sequential", "model@models.qvalue_model: value"]
        _deterministic(body)
        body["loss"] = {"actor_network": "${models.policy_model}", "value_network": "${models.qvalue_model}",
                        "gamma": 0.99}
        body["collector"]["policy"] = "${models.policy_model}"
    else:
        # a tanh-normal actor, as in TorchRL's sac_trainer
        defaults[2:2] = ["model@models.policy_model: tanh_normal", "model@models.qvalue_model: value"]
        body["models"] = {
            "policy_model": {"return_log_prob": True, "in_keys": ["observation"], "param_keys": ["loc", "scale"],
                             "out_keys": ["action"], "network": "${networks.policy_network}"},
            "qvalue_model": {"network": "${networks.qvalue_network}", "in_keys": ["observation", "action"],
                             "out_keys": ["state_action_value"]},
        }
        body["loss"] = {"actor_network": "${models.policy_model}", "qvalue_network": "${models.qvalue_model}",
                        "gamma": 0.99}
        body["collector"]["policy"] = "${models.policy_model}"
    return {"defaults": [dict([item.split(": ")]) for item in defaults] + ["_self_"], **body}


@pytest.fixture
def torchrl_app(tmp_path):
    """``compose(trainer, overrides)`` in a Hydra app of TorchRL's trainer configs (one primary config per trainer)."""
    for name in ("td3", "ddpg", "sac"):
        OmegaConf.save(OmegaConf.create(primary(name)), tmp_path / f"{name}.yaml")

    def run(name: str, overrides: list[str]):
        with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
            cfg = compose(config_name=name, overrides=overrides)
            options = GlobalHydra.instance().hydra.config_loader.get_group_options("loss")
        return cfg, options

    return run


def test_the_plugin_is_installed():
    # Hydra finds it by scanning the installed hydra_plugins namespace package (pip install . / -e .)
    # (by name: the scan executes the module again, so its classes are new objects)
    found = {f"{cls.__module__}.{cls.__qualname__}" for cls in Plugins.instance().discover(SearchPathPlugin)}
    assert "hydra_plugins.cc_torchrl_trainers.TorchRLTrainersSearchPath" in found


def test_the_plugin_ships_in_hydra_namespace_package():
    # pip install . ships the packages pyproject lists; hydra_plugins, shared with Hydra's other
    # plugins, must stay a namespace package (an __init__.py would hide theirs, or ours)
    import tomllib
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    listed = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert {"hydra_plugins", "hydra_plugins.cc_torchrl_trainers"} <= set(listed)
    assert not (repo / "hydra_plugins" / "__init__.py").exists()


def test_torchrl_apps_gain_the_options(torchrl_app):
    _, options = torchrl_app("td3", [])
    assert set(plugin.OPTIONS) <= set(options)
    assert {"td3", "sac", "ddpg"} <= set(options)  # TorchRL's own stay


def test_cc_train_groups_are_unchanged():
    # the options of cc-train's loss group: its conf/loss files and whatever the ConfigStore holds
    # under loss/ (TorchRL's, in this process, as its configs were imported); never the plugin's
    store = {name.removesuffix(".yaml") for name in ConfigStore.instance().list("loss")}
    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        hydra = GlobalHydra.instance().hydra
        options = hydra.config_loader.get_group_options("loss")
        sources = [source.full_path() for source in hydra.config_loader.get_sources()]
    assert plugin.SOURCE not in sources
    assert set(options) == {"ddpg", "td3", "sac", "sd3"} | store
    assert not any(option.startswith("cc_") for option in options)


@pytest.mark.parametrize(
    ("option", "torchrl_config"),
    [("cc_ddpg", "DDPGLossConfig"), ("cc_td3", "TD3LossConfig"), ("cc_sac", "SACLossConfig"), ("cc_sd3", "TD3LossConfig")],
)
def test_nodes_take_every_field_of_torchrl_node_with_its_default(option, torchrl_config):
    from torchrl.trainers.algorithms.configs import objectives

    from hydra_plugins.cc_torchrl_trainers._losses import NODES

    node = NODES[option]
    assert getattr(plugin, node.__name__) is node  # the package's public name for it
    ours = OmegaConf.structured(node)
    theirs = OmegaConf.structured(getattr(objectives, torchrl_config))
    for key in theirs:
        assert key in ours, f"loss={option}: TorchRL's field {key!r} is missing"
        if key != "_target_":
            assert ours[key] == theirs[key], f"loss={option}: {key}={ours[key]!r}, TorchRL's default is {theirs[key]!r}"
    if option == "cc_sd3":
        assert set(ours) - set(theirs) == {"num_samples", "beta", "importance_sampling"}


def test_sd3_node_refuses_another_ensemble_size(torchrl_app):
    cfg, _ = torchrl_app("td3", ["loss=cc_sd3", "loss.num_qvalue_nets=3"])
    with pytest.raises(InstantiationException, match="num_qvalue_nets=3 is not supported; expected 2"):
        instantiate(cfg.trainer)


def test_sac_node_refuses_discrete(torchrl_app):
    cfg, _ = torchrl_app("sac", ["loss=cc_sac", "loss.discrete=true"])
    with pytest.raises(InstantiationException, match="discrete=True is not supported"):
        instantiate(cfg.trainer)


def test_nodes_are_typed_as_torchrl(torchrl_app):
    # a misspelt field fails at composition, as with TorchRL's node
    with pytest.raises(ConfigCompositionException):
        torchrl_app("td3", ["loss=cc_td3", "loss.loss_fuction=l2"])


def _train(cfg):
    torch.manual_seed(0)
    trainer = instantiate(cfg.trainer)
    try:
        loss = trainer.loss_module
        before = {k: v.detach().clone() for k, v in loss.named_parameters()}
        trainer.train()
    finally:
        trainer.shutdown()
    return trainer, loss, before


@pytest.mark.parametrize(
    ("trainer", "option", "cls", "extra"),
    [
        ("td3", "cc_td3", TD3Loss, []),
        ("td3", "cc_sd3", SD3Loss, ["loss.num_samples=4", "trainer.policy_update_delay=1"]),
        ("ddpg", "cc_ddpg", DDPGLoss, []),
        ("sac", "cc_sac", SACLoss, []),
    ],
)
def test_torchrl_trainer_trains_our_loss(torchrl_app, trainer, option, cls, extra):
    cfg, _ = torchrl_app(trainer, [f"loss={option}", *extra])
    trainer_obj, loss, before = _train(cfg)
    assert type(loss) is cls
    assert trainer_obj.collected_frames >= FRAMES
    # every trained parameter moved (actors, critics and SAC's temperature), and stayed finite
    for name, param in loss.named_parameters():
        assert torch.isfinite(param).all(), name
        assert not torch.equal(param.detach(), before[name]), f"{option}: {name} did not move"
    assert math.isclose(float(loss.value_estimator.gamma), 0.99, rel_tol=1e-6)
    if cls is SACLoss:  # "auto" from the action spec SACTrainer hands over: -dim(A) of Pendulum
        assert float(loss.target_entropy) == -1.0


def test_td3_trainer_acts_with_sd3_first_actor(torchrl_app):
    # TD3Trainer's collector acts with loss.actor_network (and syncs from it): with cc_sd3, pi_1 as it trains
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    cfg, _ = torchrl_app("td3", ["loss=cc_sd3", "loss.num_samples=4"])
    trainer_obj, loss, _ = _train(cfg)
    obs = TensorDict({"observation": torch.randn(5, 3)}, [5])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        acted = trainer_obj.collector.policy(obs.clone())["action"]
    torch.testing.assert_close(acted, loss.actions(obs)[0])
    assert not torch.allclose(acted, loss.actions(obs)[1])
