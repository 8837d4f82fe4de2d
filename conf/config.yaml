# cc-train's top-level config. Every group's options extend the group's typed schema
# (cc_torchrl/configs/schema.py), so unknown keys and wrong types fail at compose time.
defaults:
  - schema/config@_here_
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
    # the job's name (its log, <run dir>/train.log), as the entry point's module, not the task function's
    name: train
    chdir: false
  hydra_logging:
    loggers:
      # optional sweepers' dependencies that announce each of their plugins at INFO (Optuna's alembic)
      alembic:
        level: WARNING
  help:
    app_name: cc-train
    header: |
      cc-train: off-policy continuous control (DDPG, TD3, SAC, SD3) on TorchRL.
      ${cc.exit_statuses:}
    footer: |
      Examples: cc-train loss=td3 env=hopper | cc-train experiment=td3_paper env=halfcheetah |
      cc-train -m loss=td3,sac seed=0,1,2 | cc-train resume=true hydra.run.dir=<the run's directory>
      ${cc.resume_free:}
      Use --hydra-help for Hydra's own flags.
    # the groups to pick options from (the schemas' own groups are not options)
    template: |
      ${hydra.help.header}
      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      ${cc.groups:}
      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
  callbacks:
    # refuses an output directory that cannot be written, in one line, before Hydra writes to it
    output_dir_check:
      _target_: cc_torchrl.run_records.OutputDirCheck
    # on resume=true, what the run's .hydra/ held before Hydra wrote over it (the run keeps its own config)
    resume_record:
      _target_: cc_torchrl.run_records.ResumeRecord
    # every job of a sweep runs; the failed ones are listed at the end, with exit status and directory
    sweep_report:
      _target_: cc_torchrl.run_records.SweepReport
