# OSCAR's trainer. The schema is oscar_torchrl.train.config.Config (base_config in the ConfigStore).
defaults:
  - base_config
  - env: halfcheetah
  - dataset: medium-replay
  - algo: oscar
  - _self_

hydra:
  run:
    dir: outputs/${algo.name}-${env.name}-${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: train  # the run log is train.log, whether started by train.py or oscar-train
    chdir: false
  callbacks:
    check_output_dir:
      _target_: oscar_torchrl.train.hydra_callbacks.CheckOutputDir
