# @package _global_
# Fujimoto et al. (2018), "Addressing Function Approximation Error in Actor-Critic Methods":
# 400-300 ReLU networks, Adam 1e-3, batch 100, tau 0.005, 10k random warm-up steps.
defaults:
  - override /loss: td3
  - override /network: paper_400_300
  - override /replay: uniform
  - override /target_updater: soft

optim:
  lr: 1e-3
  batch_size: 100
collector:
  init_random_frames: ${cc.warmup:10000}  # the paper's 10k, or a tenth of a smaller budget
target_updater:
  tau: 0.005
