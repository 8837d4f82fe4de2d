"""TD3 on Pendulum-v1 in a hand-written TorchRL loop, with cc_torchrl's TD3Loss.

Everything except the loss is TorchRL's own: the environment (``GymEnv``), the exploration
noise (``AdditiveGaussianModule``), the ``Collector``, the replay buffer and the
``SoftUpdate`` target updater. The loop shows TD3's delayed policy update: the critics step
every update, the actor and the targets every ``policy_delay`` updates.

Run ``python examples/compose_td3.py --help`` for the options; the defaults train for 10k
frames (a few minutes on two CPU cores) and print the evaluation return.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ExplorationType, GymEnv, set_exploration_type
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate

from cc_torchrl.modules import make_deterministic_actor, make_qvalue
from cc_torchrl.objectives import TD3Loss


def evaluate(env: GymEnv, actor, episodes: int) -> float:
    """Mean return of the deterministic actor over ``episodes`` episodes."""
    returns = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(1000, actor, break_when_any_done=True)
            returns.append(rollout["next", "reward"].sum().item())
    return sum(returns) / len(returns)


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-frames", type=int, default=10_000)
    parser.add_argument("--init-random-frames", type=int, default=1_000)
    parser.add_argument("--frames-per-batch", type=int, default=100)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--policy-delay", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    env = GymEnv("Pendulum-v1")
    env.set_seed(args.seed)
    spec = env.action_spec
    obs_dim = env.observation_spec["observation"].shape[-1]
    scale = (spec.space.high - spec.space.low) / 2  # the papers' noise is a fraction of this

    actor = make_deterministic_actor(obs_dim, spec, hidden_sizes=(args.hidden, args.hidden))
    critic = make_qvalue(obs_dim, spec.shape[-1], hidden_sizes=(args.hidden, args.hidden))
    loss = TD3Loss(actor, critic, action_spec=spec, policy_noise=0.2 * scale, noise_clip=0.5 * scale)
    loss.make_value_estimator(gamma=0.99)
    target_updater = SoftUpdate(loss, tau=0.005)
    critic_optim = torch.optim.Adam(loss.qvalue_network_params.parameters(), lr=3e-4)
    actor_optim = torch.optim.Adam(loss.actor_network_params.parameters(), lr=3e-4)

    # the loss trains the actor's own parameters, so the collector's policy is always current
    exploration = TensorDictSequential(
        actor, AdditiveGaussianModule(spec, sigma_init=0.1 * float(scale.max()), sigma_end=0.1 * float(scale.max()))
    )
    collector = Collector(
        env,
        exploration,
        frames_per_batch=args.frames_per_batch,
        total_frames=args.total_frames,
        init_random_frames=args.init_random_frames,
        auto_register_policy_transforms=True,
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.total_frames), batch_size=args.batch_size)

    updates = 0
    collected = 0
    for batch in collector:
        buffer.extend(batch.reshape(-1))
        collected += batch.numel()
        if collected <= args.init_random_frames:  # warm-up: random actions, no updates
            continue
        for _ in range(batch.numel()):  # one update per collected frame
            sample = buffer.sample()
            loss_qvalue, _ = loss.value_loss(sample)
            critic_optim.zero_grad()
            loss_qvalue.backward()
            critic_optim.step()
            updates += 1
            if updates % args.policy_delay == 0:  # delayed policy update
                loss_actor, _ = loss.actor_loss(sample)
                actor_optim.zero_grad()
                loss_actor.backward()
                actor_optim.step()
                target_updater.step()
    collector.shutdown()

    result = evaluate(env, actor, args.eval_episodes)
    print(f"frames {collected}  updates {updates}  evaluation return {result:.1f}")
    return result


if __name__ == "__main__":
    main()
