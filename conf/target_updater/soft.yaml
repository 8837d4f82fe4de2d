defaults:
  - /schema/target_updater/target_updater@_here_
  - _self_

name: soft
tau: 0.005
