defaults:
  - /schema/replay/replay@_here_
  - _self_

# Schaul et al. (2016), proportional variant
name: prioritized
alpha: 0.6
beta: 0.4
beta_end: 1.0
