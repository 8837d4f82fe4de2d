defaults:
  - /schema/loss/sac@_here_
  - _self_

# Haarnoja et al. (2018): automatic temperature, target entropy -dim(A).
