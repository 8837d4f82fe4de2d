defaults:
  - base_replay
  - _self_

name: uniform
