defaults:
  - /schema/loss/sd3@_here_
  - _self_

# Pan et al. (2020): K = 50 candidates; beta null takes the paper's per-task value.
