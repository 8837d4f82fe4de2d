defaults:
  - /schema/env/env@_here_
  - _self_

name: Pendulum-v1
default_frames: 8000
