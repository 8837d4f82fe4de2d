"""A NaN or Inf in any loss or gradient stops the run, names the term and the frame, applies no update; a NaN or
Inf observation or reward is caught when collected, before it reaches the buffer or a checkpoint."""

import json
import math

import pytest
import torch

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, load_checkpoint
from cc_torchrl.trainers.update import NonFiniteError
from tests.cli import cc_train
from tests.conftest import tiny
from tests.objectives.helpers import make_batch
from tests.reliability.envs import NAN_OBSERVATION, NAN_REWARD
from tests.trainers.helpers import make_loss, make_step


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


NON_FINITE_DATA = [(NAN_REWARD, "next.reward"), (NAN_OBSERVATION, "next.observation")]


@pytest.mark.parametrize("env, key", NON_FINITE_DATA, ids=[k for _, k in NON_FINITE_DATA])
def test_non_finite_data_is_caught_when_collected_and_never_reaches_a_checkpoint(tmp_path, env, key):
    """The custom environment turns NaN from its 220th step; checkpoints at 100 and 200. The batch of frames
    201-250 is refused before it is stored; after the environment is fixed, resume=true finishes the run."""
    run = tmp_path / "run"
    overrides = [*tiny([f"env.name=tests.reliability.envs:{env}", "collector.total_frames=400",
                        "checkpoint.every=100", "eval.episodes=0"], "td3"), f"hydra.run.dir={run}"]
    result = cc_train(*overrides, cwd=tmp_path)
    assert result.returncode == 3, result.stderr[-2000:]
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stdout + result.stderr
    named = run / CHECKPOINT_DIR / "frames_000000000200"
    assert lines[0] == (
        f"cc-train: error: non-finite {key} (nan) from env.name='tests.reliability.envs:{env}' at frame 220: the run "
        f"stopped before storing its batch; the last checkpoint, {named}, is intact and holds only finite data. Fix "
        "the environment, then run again with resume=true to continue from it.")
    checkpoints = sorted(p.name for p in (run / CHECKPOINT_DIR).iterdir())
    assert checkpoints == ["frames_000000000100", "frames_000000000200"], "a checkpoint was written after the NaN"
    rb = make_replay_buffer(size=1000, batch_size=32)
    state = load_checkpoint(named, rb)
    assert state["frames"] == 200 and len(rb) == 200
    held = rb.storage._storage[: len(rb)]
    assert all(torch.isfinite(v).all() for v in held.values(True, True) if v.is_floating_point())
    assert all(torch.isfinite(v).all() for v in state["loss"].values() if v.is_floating_point())
    assert not (run / "summary.json").exists()
    # the environment fixed: the same command with resume=true finishes from the intact checkpoint
    result = cc_train(*overrides, "resume=true", cwd=tmp_path, env={"CC_TEST_NAN_AFTER": str(10**9)})
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["resumed_from_frames"], summary["frames"]) == (200, 400)
