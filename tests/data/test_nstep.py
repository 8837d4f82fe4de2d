"""n-step returns: TorchRL's MultiStep on a trajectory, then the loss's target, against a hand computation."""

import pytest
import torch
from tensordict import TensorDict

from cc_torchrl.data import NStepTransitions
from cc_torchrl.objectives import TD3Loss
from tests.conftest import compose_config, tiny
from tests.objectives.helpers import ACT_DIM, OBS_DIM, SPEC, critics, deterministic_actor

GAMMA, N = 0.9, 3


def trajectory(steps=9, terminal_at=5, truncated_at=None):
    """One batch of collected steps: two episodes, the first ending in a termination."""
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(steps + 1, OBS_DIM, generator=g)
    terminated = torch.zeros(steps, 1, dtype=torch.bool)
    terminated[terminal_at] = True
    truncated = torch.zeros(steps, 1, dtype=torch.bool)
    if truncated_at is not None:
        truncated[truncated_at] = True
    return TensorDict({
        "observation": obs[:-1],
        "action": torch.rand(steps, ACT_DIM, generator=g) - 0.5,
        "next": {"observation": obs[1:], "reward": torch.randn(steps, 1, generator=g),
                 "done": terminated | truncated, "terminated": terminated, "truncated": truncated},
    }, [steps])


@pytest.mark.parametrize("truncated_at", [None, 2])
def test_n_step_targets_match_a_hand_computation(truncated_at):
    raw = trajectory(truncated_at=truncated_at)
    batch = NStepTransitions(gamma=GAMMA, n_steps=N)(raw.clone())
    loss = TD3Loss(deterministic_actor(), critics(2), action_spec=SPEC, policy_noise=0.0)
    loss.make_value_estimator(gamma=GAMMA)
    _, meta = loss.value_loss(batch)
    # by hand, from the raw steps: sum the rewards up to N steps within the episode, then
    # bootstrap from the state after them unless the episode terminated in the window
    reward, done = raw["next", "reward"].squeeze(-1), raw["next", "done"].squeeze(-1)
    terminated, steps = raw["next", "terminated"].squeeze(-1), raw.shape[0]
    for t in range(steps):
        ret, k = 0.0, 0
        while True:
            ret += GAMMA**k * float(reward[t + k])
            k += 1
            if done[t + k - 1] or k == N or t + k == steps:
                break
        end = t + k - 1
        torch.testing.assert_close(batch["next", "observation"][t], raw["next", "observation"][end])
        expected = ret if terminated[end] else ret + GAMMA**k * float(meta["next_state_value"][t])
        torch.testing.assert_close(meta["target_value"][t], torch.tensor(expected), atol=1e-5, rtol=1e-5,
                                   msg=lambda m, t=t: f"step {t}: {m}")
    # a window into the termination does not bootstrap from the terminal state
    assert bool(batch["next", "terminated"][3]) and bool(batch["next", "terminated"][4])


@pytest.mark.parametrize("loss", ["ddpg", "td3", "sac", "sd3"])
def test_every_loss_trains_with_n_step_returns(tmp_path, loss):
    from cc_torchrl.trainers.loop import train

    summary = train(compose_config(tiny(["loss.n_step=3", "eval.episodes=0"], loss)), tmp_path)
    assert summary["frames"] == 300
    # the buffer holds n-step transitions: their step counts are saved with it
    assert list((tmp_path / "checkpoints").rglob("steps_to_next_obs*")), "no n-step transitions were stored"


def test_a_run_stores_each_transition_with_the_observation_n_steps_on(tmp_path):
    """The replay buffer of a run, as its checkpoint saved it: a transition's next observation is the
    observation ``steps_to_next_obs`` steps on, or the last of its episode where the window reaches the
    episode's end; the window is 3, shorter only where the batch (40 frames) or the episode (50 steps) ends."""
    from cc_torchrl.trainers.checkpoint import latest_checkpoint
    from cc_torchrl.trainers.loop import train

    train(compose_config(tiny(["loss.n_step=3", "eval.episodes=0", "collector.total_frames=200",
                               "collector.frames_per_batch=40", "collector.init_random_frames=80",
                               "checkpoint.every=200"], "td3")), tmp_path)
    stored = TensorDict.load_memmap(latest_checkpoint(tmp_path) / "replay" / "data")["transitions"]
    obs, nxt, done = stored["observation"], stored["next", "observation"], stored["next", "done"].squeeze(-1)
    steps = stored["steps_to_next_obs"].reshape(-1)
    assert len(stored) == 200
    for t in range(len(stored) - 3):
        k = int(steps[t])
        left_in_batch, left_in_episode = 40 - t % 40, int(done[t:].int().argmax()) + 1
        assert k == min(3, left_in_batch, left_in_episode), t
        if done[t + k - 1]:  # the window ends the episode: its last next observation
            assert torch.equal(nxt[t], nxt[t + k - 1]), t
        else:
            assert torch.equal(nxt[t], obs[t + k]), t


def test_n_step_returns_with_prioritized_replay(tmp_path):
    from cc_torchrl.trainers.loop import train

    summary = train(compose_config(tiny(["loss.n_step=3", "replay=prioritized", "eval.episodes=0"], "td3")), tmp_path)
    assert summary["frames"] == 300


@pytest.mark.parametrize(("overrides", "message"), [
    (["loss.n_step=0"], "loss.n_step=0 is not supported; expected an integer >= 1."),
    (["loss.n_step=80"], "loss.n_step=80 is longer than the 50 steps each environment copy takes in a batch"),
    (["loss.n_step=3", "loss.gamma=0"], "loss.n_step=3 with loss.gamma=0"),
])
def test_bad_n_step_values_are_refused(tmp_path, overrides, message):
    from cc_torchrl.configs import ConfigError
    from cc_torchrl.trainers.loop import train

    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        train(compose_config(tiny(overrides, "td3")), tmp_path)
