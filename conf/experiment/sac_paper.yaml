# @package _global_
# Haarnoja et al. (2018), "Soft Actor-Critic Algorithms and Applications": 256-256 networks,
# Adam 3e-4, batch 256, tau 0.005, learned temperature with target entropy -dim(A).
defaults:
  - override /loss: sac
  - override /network: default
  - override /replay: uniform
  - override /target_updater: soft

optim:
  lr: 3e-4
  batch_size: 256
collector:
  init_random_frames: ${cc.warmup:10000}  # the paper's 10k, or a tenth of a smaller budget
