defaults:
  - base_env
  - _self_

name: Hopper-v5
default_frames: 1000000
