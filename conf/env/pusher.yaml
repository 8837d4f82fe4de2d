defaults:
  - base_env
  - _self_

name: Pusher-v5
default_frames: 1000000
