# @package _global_
# Pan, Cai & Huang (2020), "Softmax Deep Double Deterministic Policy Gradients": TD3's settings,
# K = 50, beta from the per-task table (loss.beta null), sequential pair updates.
# (For Humanoid the paper uses 256-256 networks, batch 256 and lr 3e-4.)
defaults:
  - override /loss: sd3
  - override /network: paper_400_300
  - override /replay: uniform
  - override /target_updater: soft

loss:
  num_samples: 50
  beta: null
  importance_sampling: false
  sequential: true
optim:
  lr: 1e-3
  batch_size: 100
collector:
  init_random_frames: ${cc.warmup:10000}  # the paper's 10k, or a tenth of a smaller budget
