defaults:
  - base_env
  - _self_

name: InvertedPendulum-v5
default_frames: 20000
