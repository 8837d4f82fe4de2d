defaults:
  - base_target_updater
  - _self_

name: hard
interval: 1000
