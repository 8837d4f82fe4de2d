"""A NaN or Inf in any loss or gradient stops the run, names the term and the frame, applies no update."""

import math
import re

import pytest
import torch
from torchrl.objectives import SoftUpdate

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.objectives import DDPGLoss, PairSoftUpdate, SACLoss, SD3Loss, TD3Loss
from cc_torchrl.trainers import UpdateStep
from cc_torchrl.trainers.builders import build_optimizers
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, read_state
from cc_torchrl.trainers.update import NonFiniteError
from tests.conftest import tiny
from tests.objectives.helpers import SPEC, critics, deterministic_actor, make_batch, stochastic_actor
from tests.reliability.envs import NAN_REWARD
from tests.reliability.helpers import run_cc_train

OPTIM = {"lr": 1e-3, "actor_lr": None, "critic_lr": None, "alpha_lr": None, "critic_weight_decay": 0.0}


def make_loss(name):
    if name == "ddpg":
        return DDPGLoss(deterministic_actor(), critics(1)[0])
    if name == "td3":
        return TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC)
    if name == "sac":
        return SACLoss(stochastic_actor(), critics(2), action_spec=SPEC)
    return SD3Loss(deterministic_actor(), critics(1)[0], action_spec=SPEC, num_samples=4)


def make_step(loss, **kwargs):
    updater = (PairSoftUpdate if isinstance(loss, SD3Loss) else SoftUpdate)(loss, tau=0.1)
    return UpdateStep(loss, build_optimizers(loss, OPTIM), updater, **kwargs)


def snapshot(step):
    return ({k: v.clone() for k, v in step.loss.state_dict().items()},
            {k: opt.state_dict()["state"] for k, opt in step.optimizers.items()})


def assert_unchanged(step, before):
    params, optim_states = before
    now = step.loss.state_dict()  # (plus the value estimator, built on the first call)
    for key, value in params.items():
        assert torch.equal(now[key], value), f"{key} moved"
    for key, opt in step.optimizers.items():
        assert opt.state_dict()["state"] == optim_states[key], f"the {key} optimizer stepped"
    assert all(p.grad is None for opt in step.optimizers.values() for g in opt.param_groups for p in g["params"])


@pytest.mark.parametrize("name, term", [("ddpg", "loss_value"), ("td3", "loss_qvalue"), ("sac", "loss_qvalue"),
                                        ("sd3", "loss_qvalue")])
def test_a_nan_reward_stops_the_critic_update_before_it_is_applied(name, term):
    step = make_step(make_loss(name))
    rb = make_replay_buffer("prioritized", size=64, batch_size=16)
    batch = make_batch(64, seed=1)
    batch["next", "reward"][3] = math.nan
    rb.extend(batch)
    priorities = torch.tensor([rb.sampler._sum_tree[i] for i in range(64)])
    rb.sample = lambda: batch[:16].clone()  # the NaN row is in every sample
    before = snapshot(step)
    with pytest.raises(NonFiniteError) as caught:
        step(rb)
    err = caught.value
    assert (err.term, err.kind, err.update) == (term, "loss", 1) and math.isnan(err.value)
    assert str(err).startswith(f"non-finite {term} (nan) at update 1: the run stopped without applying this update")
    assert_unchanged(step, before)
    after = torch.tensor([rb.sampler._sum_tree[i] for i in range(64)])
    assert torch.equal(priorities, after), "NaN TD errors reached the priorities"


def test_an_infinite_gradient_stops_the_actor_update_before_it_is_applied():
    step = make_step(make_loss("td3"), policy_delay=1)
    rb = make_replay_buffer(size=64, batch_size=16)
    rb.extend(make_batch(64, seed=1))
    first = next(iter(step.loss.actor_network_params.values(True, True)))
    hook = first.register_hook(lambda grad: grad * math.inf)
    actor = step.loss.actor_network_params.detach().clone()
    critic = step.loss.qvalue_network_params.detach().clone()
    with pytest.raises(NonFiniteError) as caught:
        step(rb)
    hook.remove()
    assert (caught.value.term, caught.value.kind) == ("loss_actor", "gradient")
    assert "non-finite gradient of loss_actor (norm " in str(caught.value)
    assert (actor == step.loss.actor_network_params).all(), "the actor moved"
    assert step.optimizers["actor"].state_dict()["state"] == {}, "the actor optimizer stepped"
    assert not (critic == step.loss.qvalue_network_params).all(), "the critic's finite update was applied"


def test_a_nan_reward_from_the_environment_ends_the_run_and_keeps_the_last_checkpoint(tmp_path):
    """The custom environment returns NaN rewards from its 220th step; checkpoints at 100 and 200."""
    run = tmp_path / "run"
    overrides = tiny([f"env.name=tests.reliability.envs:{NAN_REWARD}", "collector.total_frames=400",
                      "checkpoint.every=100", "eval.episodes=0"], "td3")
    result = run_cc_train(*overrides, f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 3, result.stderr[-2000:]
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stdout + result.stderr
    found = re.fullmatch(r"cc-train: error: non-finite loss_qvalue \(nan\) at frame (\d+) \(update \d+\): the run "
                         r"stopped without applying this update; the last checkpoint, (\S+), is intact\. .*", lines[0])
    assert found, lines[0]
    frame, named = int(found.group(1)), found.group(2)
    assert 220 < frame <= 400
    checkpoints = sorted(p.name for p in (run / CHECKPOINT_DIR).iterdir())
    assert checkpoints == ["frames_000000000100", "frames_000000000200"], "a checkpoint was written after the NaN"
    assert named == str(run / CHECKPOINT_DIR / "frames_000000000200")
    state = read_state(named)
    assert state["frames"] == 200
    assert all(torch.isfinite(v).all() for v in state["loss"].values() if v.is_floating_point())
    assert not (run / "summary.json").exists()
