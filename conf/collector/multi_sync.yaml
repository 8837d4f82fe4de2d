defaults:
  - base_collector
  - _self_

name: multi_sync
num_workers: 2
