defaults:
  - /schema/loss/td3@_here_
  - _self_

# Fujimoto et al. (2018): sigma 0.2 and c 0.5 of the action scale, actor every 2 critic steps.
