defaults:
  - /schema/env/env@_here_
  - _self_

name: InvertedPendulum-v5
default_frames: 20000
