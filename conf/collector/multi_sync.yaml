defaults:
  - /schema/collector/collector@_here_
  - _self_

name: multi_sync
num_workers: 2
