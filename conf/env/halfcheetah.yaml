defaults:
  - base_env
  - _self_

name: HalfCheetah-v5
default_frames: 1000000
