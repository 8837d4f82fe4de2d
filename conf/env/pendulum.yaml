defaults:
  - base_env
  - _self_

name: Pendulum-v1
default_frames: 8000
