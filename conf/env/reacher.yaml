defaults:
  - /schema/env/env@_here_
  - _self_

name: Reacher-v5
default_frames: 1000000
