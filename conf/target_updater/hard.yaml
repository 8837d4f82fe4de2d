defaults:
  - /schema/target_updater/target_updater@_here_
  - _self_

name: hard
interval: 1000
