defaults:
  - /schema/loss/ddpg@_here_
  - _self_

# DDPG as in the TD3 paper's re-implementation: Gaussian exploration, target actor and critic.
