defaults:
  - /schema/optim/optim@_here_
  - _self_
