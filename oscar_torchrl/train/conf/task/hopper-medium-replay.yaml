# @package _global_
# env=hopper dataset=medium-replay in one choice, so a multirun can sweep (env, dataset) pairs: +task=a,b,...
defaults:
  - override /env: hopper
  - override /dataset: medium-replay
