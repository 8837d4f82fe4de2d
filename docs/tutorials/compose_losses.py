"""
Composing the losses in your own loop
=====================================

``cc-train`` is one way to use the losses; this tutorial is the other: a training loop written
by hand from TorchRL's parts -- an environment, a collector, a replay buffer, a target
updater -- with a cc_torchrl loss and :class:`~cc_torchrl.trainers.UpdateStep` in the middle.
It trains TD3 on ``Pendulum-v1`` for a few hundred frames (far too few to learn the task: the
point is the wiring, and the docs build runs this file), then writes the delayed update out by
hand, and finally swaps in SD3 and SAC.

Everything below is plain TorchRL except the names imported from ``cc_torchrl``.
"""

# %%
# The environment and the networks
# --------------------------------
# :func:`~cc_torchrl.envs.make_env` is the task behind TorchRL's ``GymWrapper``, with float32
# observations and an ``InitTracker``. The builders of :mod:`cc_torchrl.modules` return TorchRL modules that read
# ``"observation"`` and write ``"action"`` / ``"state_action_value"``; the deterministic actor
# squashes its output into the action bounds, per dimension.

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate

from cc_torchrl.data import make_replay_buffer
from cc_torchrl.envs import action_scale, make_env, observation_dim
from cc_torchrl.modules import make_deterministic_actor, make_qvalue
from cc_torchrl.objectives import TD3Loss
from cc_torchrl.trainers import UpdateStep, evaluate

torch.manual_seed(0)
env = make_env("Pendulum-v1", seed=0)
spec = env.action_spec
obs_dim, act_dim = observation_dim(env), spec.shape[-1]
scale = action_scale(env)  # half the range of each action dimension: 2.0 for Pendulum
print("observation dim", obs_dim, "| action bounds", spec.space.low.tolist(), spec.space.high.tolist())

actor = make_deterministic_actor(obs_dim, spec, hidden_sizes=(64, 64))
critic = make_qvalue(obs_dim, act_dim, hidden_sizes=(64, 64))

# %%
# The loss, its target updater and the update step
# ------------------------------------------------
# The papers give the smoothing noise in units of the action scale; the constructor takes
# action units, so multiply (``cc-train`` does the same conversion). ``TD3Loss`` expands the one
# critic into a twin ensemble with independently initialised parameters.
#
# :class:`~cc_torchrl.trainers.UpdateStep` runs one gradient step the same way for every loss:
# sample a batch, step the critics on ``value_loss``, write the TD errors back to a prioritized
# buffer, and every ``policy_delay`` calls step the actor and move the targets.

loss = TD3Loss(actor, critic, action_spec=spec, policy_noise=0.2 * scale, noise_clip=0.5 * scale)
loss.make_value_estimator(gamma=0.99)
target_updater = SoftUpdate(loss, tau=0.005)
optimizers = {
    "critic": torch.optim.Adam(loss.qvalue_network_params.parameters(), lr=1e-3),
    "actor": torch.optim.Adam(loss.actor_network_params.parameters(), lr=1e-3),
}
update = UpdateStep(loss, optimizers, target_updater, policy_delay=2)

# %%
# Collecting
# ----------
# The loss trains the actor's own parameters, so the policy the collector runs is always the
# current one. Exploration adds Gaussian noise of 0.1 action scales; TorchRL's collector acts
# uniformly at random for the first ``init_random_frames`` frames.

exploration = AdditiveGaussianModule(spec, sigma_init=0.1, sigma_end=0.1, std=1.0)
exploration.std = scale.clone()  # per-dimension standard deviation: 0.1 * scale
policy = TensorDictSequential(actor, exploration)

total_frames, warmup = 600, 200
collector = Collector(env, policy, frames_per_batch=100, total_frames=total_frames, init_random_frames=warmup)
buffer = make_replay_buffer("uniform", size=total_frames, batch_size=64)

# %%
# The loop
# --------
# One update per collected frame once the warm-up is over. The metrics ``UpdateStep`` returns
# are the losses' detached diagnostics (see :doc:`/algorithms/td3`): ``q_mean`` is the mean
# Q value, ``q_gap`` the mean disagreement of the twin critics. ``loss_actor`` is present only
# on the actor steps, every second update.

history = []
frames = 0
for batch in collector:
    buffer.extend(batch.reshape(-1))
    frames += batch.numel()
    if frames <= warmup:
        continue
    for _ in range(batch.numel()):
        metrics = update(buffer)
        history.append({key: float(value) for key, value in metrics.items()})
collector.shutdown()

print(f"{frames} frames, {update.num_updates} updates")
print("last update:", {key: round(value, 3) for key, value in history[-1].items()})
actor_steps = sum("loss_actor" in h for h in history)
print(f"actor steps: {actor_steps} of {len(history)} updates (policy_delay=2)")

# %%
# Evaluation runs the policy under ``ExplorationType.DETERMINISTIC``, which turns the
# exploration noise off. A Pendulum episode lasts 200 steps with rewards between -16.3 and 0.

returns = evaluate(env, policy, episodes=1, max_steps=200)
print(f"evaluation return after {frames} frames: {returns[0]:.1f}")

# %%
# What the critics did
# --------------------

import matplotlib.pyplot as plt

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot([h["q_mean"] for h in history], label="q_mean")
ax.plot([h["target_mean"] for h in history], label="target_mean")
ax.plot([h["q_gap"] for h in history], label="q_gap")
ax.set_xlabel("update")
ax.legend()
ax.grid(alpha=0.3)
fig.tight_layout()

# %%
# The delayed update, written out
# -------------------------------
# ``UpdateStep`` is a convenience, not a requirement: the losses' ``value_loss`` and
# ``actor_loss`` are public so that any loop can run them at different rates. This is TD3's
# update by hand. ``value_loss`` writes the TD error under ``"td_error"`` in the batch itself,
# which is what a prioritized buffer reads back with ``update_tensordict_priority``.

sample = buffer.sample()
for step in range(1, 5):
    loss_qvalue, meta = loss.value_loss(sample)
    optimizers["critic"].zero_grad()
    loss_qvalue.backward()
    optimizers["critic"].step()
    actor_step = step % 2 == 0
    if actor_step:  # the delayed policy update: actor and targets every second step
        loss_actor, _ = loss.actor_loss(sample)
        optimizers["actor"].zero_grad()
        loss_actor.backward()
        optimizers["actor"].step()
        target_updater.step()
    print(f"step {step}: loss_qvalue {loss_qvalue.item():8.3f}  actor step {actor_step!s:5}  "
          f"td_error in the batch {tuple(sample['td_error'].shape)}")
    sample = buffer.sample()

# %%
# Swapping the loss
# -----------------
# Every loss has the same constructor shape, the same ``value_loss`` / ``actor_loss`` split and
# the same keys, so the rest of the loop does not change. SD3 trains two actors and two critics;
# :class:`~cc_torchrl.objectives.SD3Policy` acts by its rule (the actor whose own critic
# scores its action higher), and :class:`~cc_torchrl.objectives.PairSoftUpdate` is the soft
# updater that can also move one pair's targets at a time. Here it trains from the buffer the
# TD3 run filled.

from cc_torchrl.modules import make_tanh_normal_actor
from cc_torchrl.objectives import PairSoftUpdate, SACLoss, SD3Loss, SD3Policy

sd3 = SD3Loss(
    make_deterministic_actor(obs_dim, spec, hidden_sizes=(64, 64)),
    make_qvalue(obs_dim, act_dim, hidden_sizes=(64, 64)),
    action_spec=spec,
    num_samples=10,
    beta=0.05,
    policy_noise=0.2 * scale,
    noise_clip=0.5 * scale,
)
sd3.make_value_estimator(gamma=0.99)
sd3_update = UpdateStep(
    sd3,
    {
        "critic": torch.optim.Adam(sd3.qvalue_network_params.parameters(), lr=1e-3),
        "actor": torch.optim.Adam(sd3.actor_network_params.parameters(), lr=1e-3),
    },
    PairSoftUpdate(sd3, tau=0.005),
    sequential=True,  # the reference's schedule: pair 1 on one batch, then pair 2 on a fresh one
)
for _ in range(20):
    sd3_metrics = sd3_update(buffer)
print("SD3:", {key: round(float(value), 3) for key, value in sd3_metrics.items()})
print("SD3Policy action:", SD3Policy(sd3)(env.reset())["action"])

# %%
# SAC needs a stochastic actor and an optimizer for its temperature; ``UpdateStep`` steps it
# after each actor step.

sac = SACLoss(
    make_tanh_normal_actor(obs_dim, spec, hidden_sizes=(64, 64)),
    make_qvalue(obs_dim, act_dim, hidden_sizes=(64, 64)),
    action_spec=spec,
)
sac.make_value_estimator(gamma=0.99)
sac_update = UpdateStep(
    sac,
    {
        "critic": torch.optim.Adam(sac.qvalue_network_params.parameters(), lr=3e-4),
        "actor": torch.optim.Adam(sac.actor_network_params.parameters(), lr=3e-4),
        "alpha": torch.optim.Adam([sac.log_alpha], lr=3e-4),
    },
    SoftUpdate(sac, tau=0.005),
)
for _ in range(20):
    sac_metrics = sac_update(buffer)
print("SAC:", {key: round(float(value), 3) for key, value in sac_metrics.items()})

# %%
# Where next
# ----------
# * :doc:`/algorithms/index` -- what each loss computes, reads, writes and logs.
# * :doc:`/replay_and_targets` -- prioritized replay and hard target updates in this loop.
# * ``examples/compose_td3.py`` in the repository -- the same TD3 loop without ``UpdateStep``,
#   as a script with command-line options.
