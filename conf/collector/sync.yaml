defaults:
  - base_collector
  - _self_

name: sync
