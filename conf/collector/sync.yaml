defaults:
  - /schema/collector/collector@_here_
  - _self_

name: sync
