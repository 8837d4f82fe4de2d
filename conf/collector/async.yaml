defaults:
  - /schema/collector/collector@_here_
  - _self_

# TorchRL's MultiAsyncCollector: each worker collects its own batches of frames_per_batch frames
# while the learner updates; the policy weights reach the workers every sync_every updates.
name: async
num_workers: 1
