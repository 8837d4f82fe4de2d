defaults:
  - /schema/collector/collector@_here_
  - _self_

# TorchRL's RayCollector: each Ray actor collects its own batches of frames_per_batch frames while
# the learner updates (as async does); a local Ray instance, or the cluster at collector.ray_address.
name: ray
num_workers: 1
