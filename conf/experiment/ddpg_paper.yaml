# @package _global_
# Lillicrap et al. (2016), "Continuous control with deep reinforcement learning": 400-300
# networks, actor lr 1e-4, critic lr 1e-3 with L2 weight decay 1e-2, batch 64, tau 0.001,
# Ornstein-Uhlenbeck exploration (theta 0.15, sigma 0.2).
defaults:
  - override /loss: ddpg
  - override /network: paper_400_300
  - override /replay: uniform
  - override /target_updater: soft

loss:
  exploration: ou
  ou_theta: 0.15
  ou_sigma: 0.2
optim:
  actor_lr: 1e-4
  critic_lr: 1e-3
  critic_weight_decay: 1e-2
  batch_size: 64
target_updater:
  tau: 0.001
