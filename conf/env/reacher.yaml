defaults:
  - base_env
  - _self_

name: Reacher-v5
default_frames: 1000000
