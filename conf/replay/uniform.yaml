defaults:
  - /schema/replay/replay@_here_
  - _self_

name: uniform
