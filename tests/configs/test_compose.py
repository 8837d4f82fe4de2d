"""Every option of every group composes; typos and wrong types fail at compose time."""

import inspect
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

from cc_torchrl.configs import GROUP_SCHEMAS
from cc_torchrl.algorithms.ddpg import DDPGLossConfig
from cc_torchrl.algorithms.sac import SACLossConfig
from cc_torchrl.algorithms.sd3 import SD3LossConfig
from cc_torchrl.algorithms.td3 import TD3LossConfig
from cc_torchrl.algorithms import ALGORITHMS
from cc_torchrl.trainers.builders import LOSSES, PIPELINE_LOSS_KEYS
from tests.conftest import compose_config

CONF = Path(__file__).resolve().parents[2] / "conf"
GROUP_OPTIONS = [
    (group, path.stem) for group in GROUP_SCHEMAS for path in sorted((CONF / group).glob("*.yaml"))
]
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


def test_every_group_has_options():
    groups = {g for g, _ in GROUP_OPTIONS}
    assert groups == set(GROUP_SCHEMAS)
    assert {o for g, o in GROUP_OPTIONS if g == "loss"} == {"ddpg", "td3", "sac", "sd3"}
    assert {o for g, o in GROUP_OPTIONS if g == "env"} == {
        "pendulum", "inverted_pendulum", "halfcheetah", "hopper", "walker2d", "ant", "humanoid", "pusher", "reacher"
    }
    assert EXPERIMENTS == ["ddpg_paper", "sac_paper", "sd3_paper", "td3_paper"]


@pytest.mark.parametrize("group, option", GROUP_OPTIONS)
def test_every_option_composes(group, option):
    cfg = compose_config([f"{group}={option}"])
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    if group == "loss":
        assert cfg.loss.name == option
    schema = next(iter(GROUP_SCHEMAS[group].values())) if group != "loss" else GROUP_SCHEMAS["loss"][option]
    assert OmegaConf.get_type(cfg[group]) is schema


@pytest.mark.parametrize("experiment", EXPERIMENTS)
@pytest.mark.parametrize("env", ["pendulum", "hopper"])
def test_every_experiment_composes(experiment, env):
    cfg = compose_config([f"experiment={experiment}", f"env={env}"])
    assert cfg.loss.name == experiment.removesuffix("_paper")
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def test_paper_presets_set_the_papers_values():
    td3 = compose_config(["experiment=td3_paper", "env=halfcheetah"])
    assert list(td3.network.hidden_sizes) == [400, 300] and td3.optim.lr == 1e-3 and td3.optim.batch_size == 100
    assert td3.loss.policy_delay == 2 and td3.collector.init_random_frames == 10_000
    # at a small budget the paper's warm-up shrinks to a tenth of it (8,000 frames on Pendulum)
    assert compose_config(["experiment=td3_paper"]).collector.init_random_frames == 800
    sd3 = compose_config(["experiment=sd3_paper"])
    assert sd3.loss.beta is None and sd3.loss.sequential and sd3.loss.num_samples == 50
    ddpg = compose_config(["experiment=ddpg_paper"])
    assert ddpg.loss.exploration == "ou" and ddpg.target_updater.tau == 0.001
    assert ddpg.optim.actor_lr == 1e-4 and ddpg.optim.critic_weight_decay == 1e-2


def test_default_is_sac_on_pendulum():
    cfg = compose_config()
    assert cfg.loss.name == "sac" and cfg.env.name == "Pendulum-v1"
    assert cfg.replay.name == "uniform" and cfg.target_updater.name == "soft" and cfg.collector.name == "sync"
    assert cfg.logger.name == "csv" and cfg.replay.size == 1_000_000


@pytest.mark.parametrize(
    "override",
    ["optim.lrr=1", "loss.num_samplez=3", "env.nmae=Hopper-v5", "seeed=1"],
)
def test_unknown_keys_fail_at_compose_time(override):
    with pytest.raises((ConfigCompositionException, ConfigAttributeError, ConfigKeyError)):
        compose_config(["loss=sd3", override])


@pytest.mark.parametrize("override", ["optim.lr=fast", "collector.total_frames=many", "network.hidden_sizes=[a]",
                                      "loss.fixed_alpha=maybe"])
def test_wrong_types_fail_at_compose_time(override):
    with pytest.raises((ConfigCompositionException, ValidationError)):
        compose_config([override])


LOSS_SCHEMAS = {"ddpg": DDPGLossConfig, "td3": TD3LossConfig, "sac": SACLossConfig, "sd3": SD3LossConfig}
#: Constructor arguments the pipeline leaves at their defaults (or fills itself).
NOT_CONFIGURED = {"actor_network", "qvalue_network", "value_network", "action_spec", "separate_losses", "reduction",
                  "use_prioritized_weights", "delay_actor", "delay_qvalue",
                  # TorchRL's constructor surface, taken for drop-in use and not a pipeline choice:
                  # loss.gamma goes to make_value_estimator, the action bounds come from the env's spec
                  "gamma", "priority_key", "bounds", "deactivate_vmap", "delay_value", "skip_done_states",
                  "scalar_output_mode"}


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_loss_schema_matches_the_constructor(name):
    """One field per constructor argument, with the constructor's default (config parity)."""
    params = inspect.signature(LOSSES[name]).parameters
    fields = {f: v for f, v in OmegaConf.to_container(OmegaConf.structured(LOSS_SCHEMAS[name])).items()
              if f not in PIPELINE_LOSS_KEYS | ALGORITHMS[name].pipeline_keys}
    missing = set(params) - set(fields) - NOT_CONFIGURED
    assert not missing, f"constructor arguments without a config key: {missing}"
    unknown = set(fields) - set(params)
    assert not unknown, f"config keys the constructor does not take: {unknown}"
    for field, value in fields.items():
        default = params[field].default
        if field == "beta":
            continue  # null: resolved from the paper's per-task table
        # noise keys are fractions of the action scale in the config, action units in the
        # constructor; for a unit action scale they coincide
        assert value == default, f"{field}: config default {value!r} != constructor default {default!r}"
    assert set(ALGORITHMS[name].noise_keys) <= set(fields)  # each noise key is a config key the constructor takes
    assert set(ALGORITHMS[name].noise_keys) == ({"policy_noise", "noise_clip"} if name in ("td3", "sd3") else set())
