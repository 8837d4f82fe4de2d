defaults:
  - base_target_updater
  - _self_

name: soft
tau: 0.005
