# @package _global_
# a sweep over algorithms with each one's own small settings (experiment_algo/tiny/), as a user's
# config dir would hold it: hydra.searchpath=[file://tests/conf] +experiment=tiny
train:
  steps: 200
