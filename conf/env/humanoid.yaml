defaults:
  - base_env
  - _self_

name: Humanoid-v5
default_frames: 1000000
