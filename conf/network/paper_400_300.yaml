defaults:
  - /schema/network/network@_here_
  - _self_

# the TD3, SD3 and DDPG papers' networks
hidden_sizes: [400, 300]
activation: relu
