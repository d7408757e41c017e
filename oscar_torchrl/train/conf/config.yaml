# OSCAR's trainer. Each algorithm's run config (oscar_torchrl/train/algorithms/) is the schema of
# the whole run: the algo group comes first, and a run's config holds only its algorithm's nodes.
defaults:
  - algo: oscar
  - env: halfcheetah
  - dataset: medium-replay
  - _self_
  # +experiment=<name> sets the nodes every run has (experiment/<name>.yaml) and, where an
  # algorithm has nodes of its own to set, experiment_algo/<name>/<algo>.yaml
  - optional experiment_algo: ${oc.select:experiment,none}/${algo}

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
      _target_: oscar_torchrl.train.cli.hydra_callbacks.CheckOutputDir
