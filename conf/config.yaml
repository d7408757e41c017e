# OSCAR's trainer. The schema is oscar_torchrl.config.Config (base_config in the ConfigStore).
defaults:
  - base_config
  - env: halfcheetah
  - dataset: medium-replay
  - _self_

hydra:
  run:
    dir: outputs/${env.name}-${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    check_output_dir:
      _target_: oscar_torchrl.hydra_callbacks.CheckOutputDir
