defaults:
  - base_sac
  - _self_

# Haarnoja et al. (2018): automatic temperature, target entropy -dim(A).
