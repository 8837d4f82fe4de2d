defaults:
  - base_network
  - _self_

hidden_sizes: [256, 256]
activation: relu
