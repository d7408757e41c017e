# @package _global_
# env=walker2d dataset=medium-replay in one choice, so a multirun can sweep (env, dataset) pairs: +task=a,b,...
defaults:
  - override /env: walker2d
  - override /dataset: medium-replay
