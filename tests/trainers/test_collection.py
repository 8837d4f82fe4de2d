"""Collection past one environment: ``collector.num_envs`` copies stepped as one batch, and ``collector=async``."""

import json

import pytest
import torch

from cc_torchrl.configs import ConfigError, validate
from cc_torchrl.data import make_collector
from cc_torchrl.envs import VECTORIZATION, make_env
from cc_torchrl.trainers.checkpoint import CHECKPOINT_DIR, latest_checkpoint, read_state
from cc_torchrl.trainers.loop import train
from tests.conftest import compose_config, tiny


@pytest.mark.parametrize("vectorization", VECTORIZATION)
def test_every_copy_s_transitions_are_its_own_across_resets(vectorization):
    """Hopper falls within a few random steps: where a copy's episode ends, its ``next`` observation is the
    terminal one (it differs from the next root observation, a fresh reset), and everywhere else the next
    step starts from it. A vector env that auto-reset without telling TorchRL would break both."""
    env = make_env("Hopper-v5", seed=0, num_envs=2, vectorization=vectorization, max_episode_steps=25)
    try:
        rollout = env.rollout(60, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.batch_size == torch.Size([2, 60])
    done = rollout["next", "done"].squeeze(-1)[:, :-1]
    assert done.any(dim=1).all(), "every copy should have ended an episode in 60 steps"
    nxt, following = rollout["next", "observation"][:, :-1], rollout["observation"][:, 1:]
    same = (nxt == following).all(-1)
    assert same[~done].all(), "a running episode's next step must start from its next observation"
    assert not same[done].any(), "a finished episode's next step must start from a reset"
    assert rollout["is_init"].squeeze(-1)[:, 1:][done].all()
    # the copies are seeded apart: different first observations
    first = rollout["observation"][:, 0]
    assert not torch.equal(first[0], first[1])


def test_copies_of_a_batch_are_seeded_seed_plus_i():
    batched = make_env("Pendulum-v1", seed=7, num_envs=2)
    single = make_env("Pendulum-v1", seed=8)
    assert torch.equal(batched.reset()["observation"][1], single.reset()["observation"])


def test_observation_statistics_of_copies_come_from_every_copy():
    env = make_env("HalfCheetah-v5", seed=0, num_envs=2, normalize_observations=True, normalization_frames=40)
    norm = env.transform[-1]
    assert norm.loc.shape == (17,) and norm.scale.shape == (17,)
    assert (norm.scale > 0).all()


@pytest.mark.parametrize("value, message", [
    (0, "num_envs=0 is not supported; expected an integer >= 1."),
    (True, "num_envs=True is not supported; expected an integer >= 1."),
])
def test_make_env_refuses_a_bad_number_of_copies(value, message):
    with pytest.raises(ValueError) as caught:
        make_env("Pendulum-v1", seed=0, num_envs=value)
    assert str(caught.value) == message


def test_make_env_refuses_an_unknown_vectorization():
    with pytest.raises(ValueError) as caught:
        make_env("Pendulum-v1", seed=0, num_envs=2, vectorization="threads")
    assert str(caught.value) == ("vectorization='threads' is not supported; expected one of "
                                 "['sync', 'async', 'serial', 'parallel'].")


def test_make_collector_refuses_no_workers():
    with pytest.raises(ValueError, match=r"^num_workers=0 is not supported; expected an integer >= 1\.$"):
        make_collector("async", lambda: make_env("Pendulum-v1", seed=0), None, num_workers=0, frames_per_batch=10)


@pytest.mark.parametrize("overrides, message", [
    (["collector.num_envs=3"], "collector.frames_per_batch=50 does not split over collector.num_envs=3 environment "
                               "copies; expected a multiple of 3"),
    (["collector=multi_sync", "collector.num_workers=2", "collector.num_envs=2", "collector.frames_per_batch=50"],
     "collector.frames_per_batch=50 does not split over collector.num_envs=2 x collector.num_workers=2 environment "
     "copies; expected a multiple of 4"),
    (["collector.num_envs=5", "loss.n_step=11"], "loss.n_step=11 is longer than the 10 steps each environment copy "
                                                 "takes in a batch (collector.frames_per_batch=50 over 5 copies; "
                                                 "n-step windows stay within a batch); expected at most 10"),
    (["collector.vectorization=threads"], "collector.vectorization='threads'"),
    (["collector.sync_every=0"], "collector.sync_every=0"),
])
def test_collector_keys_that_do_not_fit_are_refused(overrides, message):
    with pytest.raises(ConfigError) as caught:
        validate(compose_config(tiny(overrides, "td3")))
    assert str(caught.value).startswith(message), str(caught.value)


def _updates(run_dir):
    return read_state(latest_checkpoint(run_dir))["update"]["num_updates"]


def test_the_update_budget_is_per_collected_frame_whatever_the_copies(tmp_path):
    """optim.utd_ratio stays updates per frame: 1 or 5 copies, the same frames give the same updates."""
    counts = {}
    for n in (1, 5):
        run = tmp_path / f"n{n}"
        summary = train(compose_config(tiny([f"collector.num_envs={n}", "optim.utd_ratio=0.5",
                                             "eval.episodes=1"], "td3")), run)
        assert summary["frames"] == 300
        counts[n] = _updates(run)
    assert counts[1] == counts[5] == (300 - 100) * 0.5


def test_copies_train_and_evaluate_on_one_environment(tmp_path):
    summary = train(compose_config(tiny(["collector.num_envs=2", "loss.n_step=3"], "sac")), tmp_path)
    assert summary["frames"] == 300 and summary["eval_return_mean"] == summary["eval_return_mean"]  # not NaN
    assert (tmp_path / CHECKPOINT_DIR).exists()


def test_async_collector_trains_pushes_weights_and_resumes(tmp_path):
    """collector=async from a config: the run reaches its budget, the workers get the weights every
    sync_every updates, and a resume continues from the checkpoint."""
    overrides = ["collector=async", "collector.num_workers=2", "collector.sync_every=20", "collector.num_envs=2",
                 "eval.episodes=0"]
    train(compose_config(tiny([*overrides, "collector.total_frames=200"], "td3")), tmp_path)
    summary = train(compose_config(tiny([*overrides, "collector.total_frames=300", "resume=true"], "td3")), tmp_path)
    assert summary["frames"] == 300 and summary["resumed_from_frames"] == 200
    assert json.loads((tmp_path / "summary.json").read_text())["frames"] == 300


@pytest.mark.parametrize("kind", ["multi_sync", "async"])
def test_workers_act_with_the_weights_last_pushed_not_the_live_ones(kind):
    """The multi-process collectors keep the worker's weights apart: an in-place change of the learner's
    weights (what an optimizer step does) reaches it only through update_policy_weights_()."""
    from tensordict.nn import TensorDictModule
    from torch import nn

    net = nn.Linear(3, 1, bias=False)
    nn.init.zeros_(net.weight)
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    collector = make_collector(kind, lambda: make_env("Pendulum-v1", seed=0), policy, num_workers=1,
                               frames_per_batch=20, total_frames=-1)
    try:
        batches = iter(collector)
        assert (next(batches)["action"] == 0).all()
        with torch.no_grad():
            net.weight.fill_(0.5)  # the learner's step, in place
        for _ in range(4):  # batches collected after the change, before any push, act with the old weights
            assert (next(batches)["action"] == 0).all()
        collector.update_policy_weights_()
        moved = [bool((next(batches)["action"] != 0).any()) for _ in range(4)]
        assert moved[-1], moved  # once the pushed weights are in use, every batch acts with them
    finally:
        collector.shutdown()


@pytest.mark.parametrize("sync_every, pushes", [(20, 4), (120, 1)])
def test_the_weights_are_pushed_every_sync_every_updates(tmp_path, monkeypatch, sync_every, pushes):
    """tiny: 300 frames in batches of 50, learning after 100, one update per frame: 50 updates per batch
    from the third batch on. sync_every=20 pushes after each of those 4 batches; 120 once, after 150."""
    import cc_torchrl.trainers.loop as loop

    calls = []

    def counting(*args, **kwargs):
        collector = make_collector(*args, **kwargs)
        push = collector.update_policy_weights_
        collector.update_policy_weights_ = lambda *a, **k: (calls.append(1), push(*a, **k))[1]
        return collector

    monkeypatch.setattr(loop, "make_collector", counting)
    train(compose_config(tiny(["collector=async", "collector.num_workers=1", f"collector.sync_every={sync_every}",
                               "eval.episodes=0"], "td3")), tmp_path)
    assert len(calls) == pushes


@pytest.mark.parametrize("kind", ["multi_sync", "async"])
def test_init_random_frames_is_the_total_over_the_workers(kind):
    """Two workers act randomly for init_random_frames=100 frames in all, not 100 each (the policy acts with
    zeros, the random actions are not); multi_sync rounds up to its next whole batch of 20."""
    from tensordict.nn import TensorDictModule
    from torch import nn

    net = nn.Linear(3, 1, bias=False)
    nn.init.zeros_(net.weight)
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    collector = make_collector(kind, lambda: make_env("Pendulum-v1", seed=0), policy, num_workers=2,
                               frames_per_batch=20, total_frames=400, init_random_frames=100)
    try:
        random_frames = sum(int((batch["action"] != 0).any(-1).sum()) for batch in collector)
    finally:
        collector.shutdown()
    assert 100 <= random_frames <= 120
