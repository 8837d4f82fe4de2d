# cc-train's top-level config. Every group's options extend the group's typed schema
# (cc_torchrl/configs/schema.py), so unknown keys and wrong types fail at compose time.
defaults:
  - base_config
  - loss: sac
  - env: pendulum
  - network: default
  - replay: uniform
  - target_updater: soft
  - collector: sync
  - optim: adam
  - logger: csv
  - _self_
  - experiment: null

hydra:
  job:
    chdir: false
  callbacks:
    # refuses an output directory that cannot be written, in one line, before Hydra writes to it
    output_dir_check:
      _target_: cc_torchrl.train.OutputDirCheck
