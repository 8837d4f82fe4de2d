defaults:
  - base_env
  - _self_

name: Ant-v5
default_frames: 1000000
