defaults:
  - /schema/env/env@_here_
  - _self_

name: Humanoid-v5
default_frames: 1000000
