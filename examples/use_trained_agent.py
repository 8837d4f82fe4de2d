"""Train briefly with cc-train's pipeline, then load the trained agent, roll it out and export it.

The same steps as ``cc-train hydra.run.dir=<dir> collector.total_frames=...`` followed by
``load_agent(<dir>)``: the run is composed from ``conf/`` exactly as cc-train composes it and
trained in this process; the agent is then loaded from the run's newest checkpoint and used three
ways -- a TorchRL rollout of its own environment, a plain gymnasium loop that knows nothing of
tensordicts, and a ``torch.export`` program loaded back with torch alone.

Run ``python examples/use_trained_agent.py --help`` for the options; the defaults train SAC on
Pendulum-v1 for 4,000 frames (a minute or two on two CPU cores).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import torch
from hydra import compose, initialize_config_module

from cc_torchrl import load_agent
from cc_torchrl.trainers import train


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", default=None, help="where the run writes (default: a temporary directory)")
    parser.add_argument("--loss", default="sac", help="ddpg, td3, sac or sd3")
    parser.add_argument("--total-frames", type=int, default=4_000)
    parser.add_argument("--overrides", nargs="*", default=[], help="more cc-train overrides (key=value)")
    args = parser.parse_args(argv)

    run_dir = Path(args.run_dir or tempfile.mkdtemp(prefix="cc_run_"))
    overrides = [f"loss={args.loss}", f"collector.total_frames={args.total_frames}",
                 f"eval.every={args.total_frames // 2}", *args.overrides]
    with initialize_config_module(config_module="cc_torchrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    summary = train(cfg, run_dir)
    print(f"trained {summary['frames']} frames in {run_dir}: evaluation return {summary['eval_return_mean']:.1f}")

    # 1. the agent, and a TorchRL rollout of the run's own environment
    agent = load_agent(run_dir)  # or load_agent(run_dir, "best")
    env = agent.make_env()
    rollout = env.rollout(agent.max_episode_steps, agent.policy)
    torchrl_return = rollout["next", "reward"].sum().item()
    print(f"{agent}: TorchRL rollout of {rollout.shape[-1]} steps, return {torchrl_return:.1f}")

    # 2. plain gymnasium: NumPy observations in, NumPy actions out
    task = gym.make(agent.config.env.name, max_episode_steps=agent.max_episode_steps)
    obs, _ = task.reset(seed=0)
    gym_return, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = task.step(agent.act(obs))
        gym_return += float(reward)
        done = terminated or truncated
    print(f"gymnasium episode: return {gym_return:.1f}")

    # 3. a torch.export program: observation [B, obs_dim] -> action [B, act_dim], torch alone to load it
    path = agent.export(run_dir / "policy.pt2")
    program = torch.export.load(str(path)).module()
    batch = torch.as_tensor(rollout["observation"][:8])
    same = torch.equal(program(batch), agent.act(batch))
    print(f"exported {path}: the same actions as agent.act: {same}")
    return {"torchrl_return": torchrl_return, "gym_return": gym_return, "export_matches": same,
            "frames": agent.frames}


if __name__ == "__main__":
    main()
