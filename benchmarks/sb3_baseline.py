"""Stable-Baselines3 at the settings of one of cc-train's paper presets: the learning benchmark's baseline.

One run trains SB3's TD3, SAC or DDPG with the networks, learning rates, batch, soft-update rate,
warm-up and exploration noise of ``experiment=<algo>_paper``, one gradient step per collected
frame, and evaluates it as cc-train does: every ``--eval-every`` frames, ``--episodes``
deterministic episodes on a separate environment. It writes, like a cc-train run,

* ``<out>/summary.json``                        final and best evaluation return, frames, wall time;
* ``<out>/logs/scalars/eval/return_mean.csv``   ``frame,return`` rows of the evaluation curve.

Where SB3 cannot express a preset exactly, the difference is listed in ``DEVIATIONS``.
Run from the repository root (``benchmarks.learning --impl sb3`` calls it)::

    python -m benchmarks.sb3_baseline --algo td3 --env HalfCheetah-v5 --frames 100000 --out /tmp/sb3_td3
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

#: what SB3 runs differently from the cc-train preset of the same name
DEVIATIONS = {
    "td3": "none",
    "sac": "none",
    "ddpg": "SB3 has one learning rate for both networks and no critic-only weight decay: the actor's "
            "Adam (1e-4) and the critic's (1e-3, weight decay 1e-2) replace SB3's optimizers after "
            "construction, and SB3's learning-rate schedule is switched off",
}


def build(algo: str, env_id: str, seed: int, frames: int, n_step: int = 1):
    """The SB3 model of ``experiment=<algo>_paper`` for a budget of ``frames``.

    The warm-up is the presets' ``${cc.warmup:10000}``: 10,000 frames, or a tenth of a smaller budget
    (DDPG's preset keeps the default 1,000). With ``n_step`` > 1 the replay buffer is SB3's
    ``NStepReplayBuffer``, its counterpart of ``loss.n_step``.
    """
    import numpy as np
    import torch
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.buffers import NStepReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    import gymnasium as gym

    env = gym.make(env_id)
    warmup = min(10_000, frames // 10)
    dim = env.action_space.shape[0]
    common = dict(train_freq=1, gradient_steps=1, gamma=0.99, buffer_size=1_000_000, device="cpu",
                  seed=seed, verbose=0)
    if n_step > 1:
        common.update(replay_buffer_class=NStepReplayBuffer,
                      replay_buffer_kwargs=dict(n_steps=n_step, gamma=common["gamma"]))
    if algo == "td3":
        return TD3("MlpPolicy", env, learning_rate=1e-3, batch_size=100, tau=0.005, learning_starts=warmup,
                   policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
                   action_noise=NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim)),
                   policy_kwargs=dict(net_arch=[400, 300]), **common)
    if algo == "sac":
        return SAC("MlpPolicy", env, learning_rate=3e-4, batch_size=256, tau=0.005, learning_starts=warmup,
                   ent_coef="auto", policy_kwargs=dict(net_arch=[256, 256]), **common)
    if algo == "ddpg":

        class PaperDDPG(DDPG):
            def _update_learning_rate(self, optimizers):  # the two fixed rates set below stay
                pass

        model = PaperDDPG("MlpPolicy", env, learning_rate=1e-3, batch_size=64, tau=0.001, learning_starts=1_000,
                          action_noise=OrnsteinUhlenbeckActionNoise(np.zeros(dim), 0.2 * np.ones(dim), theta=0.15),
                          policy_kwargs=dict(net_arch=[400, 300]), **common)
        model.actor.optimizer = torch.optim.Adam(model.actor.parameters(), lr=1e-4)
        model.critic.optimizer = torch.optim.Adam(model.critic.parameters(), lr=1e-3, weight_decay=1e-2)
        return model
    raise ValueError(f"--algo={algo!r} has no SB3 baseline; expected one of {sorted(DEVIATIONS)}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sb3_baseline", description=__doc__.splitlines()[0])
    parser.add_argument("--algo", required=True, choices=sorted(DEVIATIONS))
    parser.add_argument("--env", required=True)
    parser.add_argument("--frames", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--n-step", type=int, default=1, help="n-step returns (SB3's NStepReplayBuffer)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.n_step < 1:
        parser.error(f"--n-step={args.n_step}: expected a whole number of steps >= 1")

    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    curve: list[tuple[int, float]] = []
    eval_env = gym.make(args.env)
    eval_env.reset(seed=args.seed + 10_000)

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=args.episodes, deterministic=True)
                curve.append((self.num_timesteps, float(mean)))
            return True

    model = build(args.algo, args.env, args.seed, args.frames, args.n_step)
    start = time.perf_counter()
    model.learn(args.frames, callback=Evaluate())
    wall = time.perf_counter() - start
    scalars = args.out / "logs" / "scalars" / "eval"
    scalars.mkdir(parents=True, exist_ok=True)
    with open(scalars / "return_mean.csv", "w", newline="") as f:
        csv.writer(f).writerows(curve)
    summary = {
        "env": args.env, "loss": args.algo, "seed": args.seed, "frames": args.frames,
        "eval_return_mean": curve[-1][1], "best_eval_return": max(r for _, r in curve),
        "wall_time_s": round(wall, 1), "fps": round(args.frames / wall, 1), "n_step": args.n_step,
        "deviations": DEVIATIONS[args.algo],
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
