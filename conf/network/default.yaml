defaults:
  - /schema/network/network@_here_
  - _self_

hidden_sizes: [256, 256]
activation: relu
